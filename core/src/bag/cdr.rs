//! A small CDR decoder for the handful of ROS 2 messages a survey needs (`Image`,
//! `CompressedImage`, `CameraInfo`, `Odometry`, `TFMessage`). Every length is checked
//! against what is left of the message before anything is allocated, image bytes are
//! borrowed rather than copied, and both byte orders are read. A general CDR crate
//! would bring serde derives for types we read six fields of, and no length bounds.

use std::fmt;

/// Why a message could not be decoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CdrError {
    /// The byte offset in the message where decoding stopped.
    pub offset: usize,
    pub what: String,
}

impl fmt::Display for CdrError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} (at byte {})", self.what, self.offset)
    }
}

type Result<T> = std::result::Result<T, CdrError>;

/// A cursor over one CDR-encoded message (encapsulation header included).
pub struct Reader<'a> {
    data: &'a [u8],
    /// Position in `data`; alignment is counted from the end of the 4-byte header.
    pos: usize,
    little_endian: bool,
}

const HEADER: usize = 4;

impl<'a> Reader<'a> {
    /// Reads the encapsulation header: plain CDR, little or big endian.
    pub fn new(data: &'a [u8]) -> Result<Reader<'a>> {
        let Some(head) = data.get(..HEADER) else {
            return Err(CdrError {
                offset: 0,
                what: format!(
                    "{} bytes is too short for a CDR message (4-byte header)",
                    data.len()
                ),
            });
        };
        let little_endian = match (head[0], head[1]) {
            (0, 0) => false,
            (0, 1) => true,
            (a, b) => {
                return Err(CdrError {
                    offset: 0,
                    what: format!(
                        "encapsulation {a:#04x}{b:02x} is not plain CDR (0x0000 or 0x0001)"
                    ),
                });
            }
        };
        Ok(Reader {
            data,
            pos: HEADER,
            little_endian,
        })
    }

    fn error(&self, what: impl Into<String>) -> CdrError {
        CdrError {
            offset: self.pos,
            what: what.into(),
        }
    }

    fn align(&mut self, n: usize) -> Result<()> {
        let body = self.pos - HEADER;
        let padded = body.div_ceil(n) * n + HEADER;
        if padded > self.data.len() {
            return Err(self.error("message ends inside padding"));
        }
        self.pos = padded;
        Ok(())
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        let Some(end) = end else {
            return Err(self.error(format!(
                "{what}: {n} bytes wanted, {} left",
                self.data.len() - self.pos
            )));
        };
        let bytes = &self.data[self.pos..end];
        self.pos = end;
        Ok(bytes)
    }

    fn fixed<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        self.align(N)?;
        let bytes = self.take(N, what)?;
        let mut out = [0u8; N];
        out.copy_from_slice(bytes);
        if !self.little_endian {
            out.reverse();
        }
        Ok(out)
    }

    pub fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.take(1, what)?[0])
    }
    pub fn u32(&mut self, what: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.fixed(what)?))
    }
    pub fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_le_bytes(self.fixed(what)?))
    }
    pub fn f64(&mut self, what: &str) -> Result<f64> {
        Ok(f64::from_le_bytes(self.fixed(what)?))
    }

    /// A sequence's or string's length, checked against the bytes left for `elem`-byte
    /// elements before the caller allocates anything.
    fn length(&mut self, elem: usize, what: &str) -> Result<usize> {
        let n = self.u32(what)? as usize;
        let left = self.data.len() - self.pos;
        if n.saturating_mul(elem) > left {
            return Err(self.error(format!(
                "{what}: a length of {n} does not fit in the {left} bytes left"
            )));
        }
        Ok(n)
    }

    /// A string: length with its terminating NUL, then the bytes.
    pub fn string(&mut self, what: &str) -> Result<String> {
        let n = self.length(1, what)?;
        let bytes = self.take(n, what)?;
        let bytes = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        String::from_utf8(bytes.to_vec()).map_err(|_| self.error(format!("{what}: not UTF-8")))
    }

    /// A `sequence<uint8>`, borrowed.
    pub fn bytes(&mut self, what: &str) -> Result<&'a [u8]> {
        let n = self.length(1, what)?;
        self.take(n, what)
    }

    /// A `sequence<double>`.
    pub fn f64_seq(&mut self, what: &str) -> Result<Vec<f64>> {
        let n = self.length(8, what)?;
        (0..n).map(|_| self.f64(what)).collect()
    }

    pub fn f64_array<const N: usize>(&mut self, what: &str) -> Result<[f64; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(what)?;
        }
        Ok(out)
    }
}

/// `builtin_interfaces/Time` as nanoseconds since the epoch of the clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Stamp(pub i64);

impl Stamp {
    pub fn seconds(self) -> f64 {
        self.0 as f64 * 1e-9
    }
}

impl fmt::Display for Stamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (s, ns) = (
            self.0.div_euclid(1_000_000_000),
            self.0.rem_euclid(1_000_000_000),
        );
        write!(f, "{s}.{ns:09}")
    }
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    pub stamp: Stamp,
    pub frame_id: String,
}

fn header(r: &mut Reader) -> Result<Header> {
    let sec = r.i32("header.stamp.sec")?;
    let nanosec = r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    Ok(Header {
        stamp: Stamp(sec as i64 * 1_000_000_000 + nanosec as i64),
        frame_id,
    })
}

/// `sensor_msgs/msg/Image`, its pixels borrowed from the message.
#[derive(Debug)]
pub struct Image<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: bool,
    pub step: u32,
    pub data: &'a [u8],
}

pub fn image(data: &[u8]) -> Result<Image<'_>> {
    let mut r = Reader::new(data)?;
    Ok(Image {
        header: header(&mut r)?,
        height: r.u32("height")?,
        width: r.u32("width")?,
        encoding: r.string("encoding")?,
        is_bigendian: r.u8("is_bigendian")? != 0,
        step: r.u32("step")?,
        data: r.bytes("data")?,
    })
}

/// The header alone, for a pass that needs only stamps.
pub fn header_only(data: &[u8]) -> Result<Header> {
    header(&mut Reader::new(data)?)
}

/// `sensor_msgs/msg/CompressedImage`, its bytes borrowed.
#[derive(Debug)]
pub struct CompressedImage<'a> {
    pub header: Header,
    pub format: String,
    pub data: &'a [u8],
}

pub fn compressed_image(data: &[u8]) -> Result<CompressedImage<'_>> {
    let mut r = Reader::new(data)?;
    Ok(CompressedImage {
        header: header(&mut r)?,
        format: r.string("format")?,
        data: r.bytes("data")?,
    })
}

/// `sensor_msgs/msg/CameraInfo` (binning and region of interest are read past).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub binning_x: u32,
    pub binning_y: u32,
}

pub fn camera_info(data: &[u8]) -> Result<CameraInfo> {
    let mut r = Reader::new(data)?;
    let header = header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let distortion_model = r.string("distortion_model")?;
    let d = r.f64_seq("d")?;
    let k = r.f64_array::<9>("k")?;
    let _r = r.f64_array::<9>("r")?;
    let _p = r.f64_array::<12>("p")?;
    let binning_x = r.u32("binning_x")?;
    let binning_y = r.u32("binning_y")?;
    Ok(CameraInfo {
        header,
        height,
        width,
        distortion_model,
        d,
        k,
        binning_x,
        binning_y,
    })
}

/// A 3-D rigid transform: translation and unit quaternion `(x, y, z, w)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    pub translation: [f64; 3],
    pub rotation: [f64; 4],
}

fn transform(r: &mut Reader, what: &str) -> Result<Transform> {
    Ok(Transform {
        translation: r.f64_array::<3>(what)?,
        rotation: r.f64_array::<4>(what)?,
    })
}

/// `nav_msgs/msg/Odometry`: the pose of `child_frame_id` in `header.frame_id`.
#[derive(Clone, Debug, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: Transform,
}

pub fn odometry(data: &[u8]) -> Result<Odometry> {
    let mut r = Reader::new(data)?;
    let header = header(&mut r)?;
    let child_frame_id = r.string("child_frame_id")?;
    let pose = transform(&mut r, "pose.pose")?;
    // Covariance and twist follow; a survey needs neither.
    Ok(Odometry {
        header,
        child_frame_id,
        pose,
    })
}

/// One `geometry_msgs/TransformStamped`: `parent_from_child`.
#[derive(Clone, Debug, PartialEq)]
pub struct StampedTransform {
    pub parent: String,
    pub child: String,
    pub parent_from_child: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
pub fn tf_message(data: &[u8]) -> Result<Vec<StampedTransform>> {
    let mut r = Reader::new(data)?;
    // Each TransformStamped is at least 4 + 4 + 4 + 4 + 56 bytes.
    let n = r.length(72, "transforms")?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let header = header(&mut r)?;
        let child = r.string("child_frame_id")?;
        let parent_from_child = transform(&mut r, "transform")?;
        out.push(StampedTransform {
            parent: header.frame_id,
            child,
            parent_from_child,
        });
    }
    Ok(out)
}

/// Writing CDR, for tests and fixtures: the mirror of [`Reader`] (little endian).
pub struct Writer {
    pub data: Vec<u8>,
}

impl Default for Writer {
    fn default() -> Self {
        Writer {
            data: vec![0, 1, 0, 0],
        }
    }
}

impl Writer {
    fn align(&mut self, n: usize) {
        while !(self.data.len() - HEADER).is_multiple_of(n) {
            self.data.push(0);
        }
    }
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.data.push(v);
        self
    }
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.data.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.data.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.data.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.data.extend_from_slice(s.as_bytes());
        self.data.push(0);
        self
    }
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.data.extend_from_slice(b);
        self
    }
    pub fn header(&mut self, stamp_ns: i64, frame_id: &str) -> &mut Self {
        self.i32(stamp_ns.div_euclid(1_000_000_000) as i32);
        self.u32(stamp_ns.rem_euclid(1_000_000_000) as u32);
        self.string(frame_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_round_trips_with_its_alignment() {
        let mut w = Writer::default();
        w.header(1_700_000_000_123_456_789, "cam_optical")
            .u32(2)
            .u32(3)
            .string("mono8")
            .u8(0)
            .u32(3)
            .bytes(&[1, 2, 3, 4, 5, 6]);
        let img = image(&w.data).unwrap();
        assert_eq!(img.header.frame_id, "cam_optical");
        assert_eq!(img.header.stamp, Stamp(1_700_000_000_123_456_789));
        assert_eq!(img.header.stamp.to_string(), "1700000000.123456789");
        assert_eq!((img.width, img.height, img.step), (3, 2, 3));
        assert_eq!(img.encoding, "mono8");
        assert_eq!(img.data, &[1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn doubles_align_to_eight_bytes_after_the_header() {
        let mut w = Writer::default();
        w.header(5, "odom")
            .string("base")
            .f64(1.5)
            .f64(-2.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(1.0);
        let odom = odometry(&w.data).unwrap();
        assert_eq!(odom.child_frame_id, "base");
        assert_eq!(odom.pose.translation, [1.5, -2.0, 0.0]);
        assert_eq!(odom.pose.rotation, [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn big_endian_messages_are_read() {
        // header(sec=1, nanosec=2, frame_id "a"), format "png", data [9].
        let data = [
            0, 0, 0, 0, // CDR_BE
            0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 2, b'a', 0, 0, 0, // frame_id + pad
            0, 0, 0, 4, b'p', b'n', b'g', 0, 0, 0, 0, 1, 9,
        ];
        let msg = compressed_image(&data).unwrap();
        assert_eq!(msg.header.stamp, Stamp(1_000_000_002));
        assert_eq!(msg.format, "png");
        assert_eq!(msg.data, &[9]);
    }

    #[test]
    fn lengths_beyond_the_message_are_refused_before_allocating() {
        let mut w = Writer::default();
        w.header(0, "x").u32(u32::MAX);
        let err = tf_message(&w.data[..4]).unwrap_err();
        assert!(err.what.contains("transforms"), "{err}");
        // A sequence<double> claiming four billion elements.
        let mut data = Writer::default();
        data.header(0, "x")
            .u32(480)
            .u32(640)
            .string("plumb_bob")
            .u32(u32::MAX);
        let err = camera_info(&data.data).unwrap_err();
        assert!(err.what.contains("does not fit"), "{err}");
        assert!(image(&[0, 1]).is_err());
        assert!(
            image(&[7, 7, 0, 0, 1])
                .unwrap_err()
                .what
                .contains("not plain CDR")
        );
        // Every prefix of a valid message is an error, never a panic.
        let mut w = Writer::default();
        w.header(3, "cam")
            .u32(1)
            .u32(1)
            .string("mono8")
            .u8(0)
            .u32(1)
            .bytes(&[7]);
        for n in 0..w.data.len() {
            assert!(image(&w.data[..n]).is_err(), "prefix {n}");
        }
    }
}
