//! Reading a bag's storage, streaming: MCAP files through Foxglove's `mcap` crate
//! (its sans-I/O linear reader, fed from the file in blocks, so memory does not grow
//! with the file) and rosbag2's sqlite3 `*.db3` through `rusqlite`, row by row.

use super::{BagError, Topic};
use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// One storage file of a bag.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StorageFile {
    Mcap(PathBuf),
    Sqlite(PathBuf),
}

impl StorageFile {
    pub fn path(&self) -> &Path {
        match self {
            StorageFile::Mcap(p) | StorageFile::Sqlite(p) => p,
        }
    }
}

/// How a read ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ReadEnd {
    /// Every message was read.
    Complete,
    /// The visitor asked to stop.
    Stopped,
    /// The file ends or breaks before its end: a recording that was killed. Everything
    /// before `at_byte` was read.
    Truncated { at_byte: u64, why: String },
}

/// A message as stored: its topic (an index into the bag's topics), its log time and
/// its serialised bytes.
pub struct RawMessage<'a> {
    pub topic: usize,
    pub log_time_ns: u64,
    pub data: &'a [u8],
}

/// Records (and decompressed chunks) longer than this are refused as corrupt lengths,
/// so a damaged file cannot make the reader buffer gigabytes: 512 MiB is four times an
/// 8K 16-bit RGB frame.
const RECORD_LIMIT: usize = 1 << 29;

/// Reads `file`'s topics: from the MCAP summary where the file has one, else by reading
/// it through (a file cut short has no summary).
pub fn topics(file: &StorageFile) -> Result<(Vec<Topic>, ReadEnd), BagError> {
    match file {
        StorageFile::Mcap(path) => {
            if let Some(topics) = mcap_summary(path)? {
                return Ok((topics, ReadEnd::Complete));
            }
            let mut topics = Vec::new();
            let end = read_mcap(
                path,
                &mut topics,
                &mut |_| ControlFlow::Continue(()),
                &mut |_| {},
            )?;
            Ok((topics, end))
        }
        StorageFile::Sqlite(path) => Ok((sqlite_topics(path)?, ReadEnd::Complete)),
    }
}

/// Visits every message of `file` in storage order. `topics` is the bag's topic list:
/// topics met here that it lacks are appended, and messages name their topic by its
/// index in it. `progress` gets the bytes read so far.
pub fn read(
    file: &StorageFile,
    topics: &mut Vec<Topic>,
    visit: &mut dyn FnMut(RawMessage) -> ControlFlow<()>,
    progress: &mut dyn FnMut(u64),
) -> Result<ReadEnd, BagError> {
    match file {
        StorageFile::Mcap(path) => read_mcap(path, topics, visit, progress),
        StorageFile::Sqlite(path) => read_sqlite(path, topics, visit, progress),
    }
}

fn topic_index(topics: &mut Vec<Topic>, name: &str, type_name: &str, encoding: &str) -> usize {
    if let Some(i) = topics
        .iter()
        .position(|t| t.name == name && t.type_name == type_name)
    {
        return i;
    }
    topics.push(Topic {
        name: name.to_string(),
        type_name: type_name.to_string(),
        encoding: encoding.to_string(),
        count: 0,
    });
    topics.len() - 1
}

fn mcap_error(path: &Path, e: impl std::fmt::Display) -> BagError {
    BagError::Storage {
        path: path.to_path_buf(),
        why: e.to_string(),
    }
}

fn read_mcap(
    path: &Path,
    topics: &mut Vec<Topic>,
    visit: &mut dyn FnMut(RawMessage) -> ControlFlow<()>,
    progress: &mut dyn FnMut(u64),
) -> Result<ReadEnd, BagError> {
    let mut file = std::fs::File::open(path).map_err(|e| BagError::io(path, e))?;
    let options = LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT);
    let mut reader = LinearReader::new_with_options(options);
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, usize> = HashMap::new();
    let mut read_bytes: u64 = 0;
    let mut last_reported: u64 = 0;
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                return Ok(ReadEnd::Truncated {
                    at_byte: read_bytes,
                    why: e.to_string(),
                });
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let want = need.clamp(1 << 16, 1 << 22);
                let n = file
                    .read(reader.insert(want))
                    .map_err(|e| BagError::io(path, e))?;
                reader.notify_read(n);
                read_bytes += n as u64;
                if read_bytes - last_reported >= 1 << 22 || n == 0 {
                    progress(read_bytes);
                    last_reported = read_bytes;
                }
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => {
                        return Ok(ReadEnd::Truncated {
                            at_byte: read_bytes,
                            why: format!("a record cannot be parsed: {e}"),
                        });
                    }
                };
                match record {
                    Record::Schema { header, .. } => {
                        schemas.insert(header.id, header.name);
                    }
                    Record::Channel(c) => {
                        let type_name = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                        let index = topic_index(topics, &c.topic, &type_name, &c.message_encoding);
                        channels.insert(c.id, index);
                    }
                    Record::Message { header, data } => {
                        let Some(&topic) = channels.get(&header.channel_id) else {
                            return Err(mcap_error(
                                path,
                                format!(
                                    "a message on channel {} comes before the channel is defined",
                                    header.channel_id
                                ),
                            ));
                        };
                        if let Some(t) = topics.get_mut(topic) {
                            t.count += 1;
                        }
                        let message = RawMessage {
                            topic,
                            log_time_ns: header.log_time,
                            data: &data,
                        };
                        if visit(message).is_break() {
                            return Ok(ReadEnd::Stopped);
                        }
                    }
                    Record::DataEnd(_) => break,
                    _ => {}
                }
            }
        }
    }
    progress(read_bytes);
    Ok(ReadEnd::Complete)
}

/// The topics and message counts of an MCAP file's summary section; `None` where the
/// file has no summary with statistics (a recording cut short).
fn mcap_summary(path: &Path) -> Result<Option<Vec<Topic>>, BagError> {
    let mut file = std::fs::File::open(path).map_err(|e| BagError::io(path, e))?;
    let len = file
        .seek(SeekFrom::End(0))
        .map_err(|e| BagError::io(path, e))?;
    // Footer record (opcode, length, 20-byte body) then the closing magic.
    const TAIL: u64 = 1 + 8 + 20 + 8;
    if len < TAIL + 8 {
        return Ok(None);
    }
    let mut tail = [0u8; TAIL as usize];
    file.seek(SeekFrom::Start(len - TAIL))
        .and_then(|_| file.read_exact(&mut tail))
        .map_err(|e| BagError::io(path, e))?;
    if &tail[29..] != mcap::MAGIC || tail[0] != mcap::records::op::FOOTER {
        return Ok(None);
    }
    let summary_start = u64::from_le_bytes(tail[9..17].try_into().unwrap_or_default());
    if summary_start == 0 || summary_start >= len - TAIL {
        return Ok(None);
    }
    let size = (len - TAIL - summary_start) as usize;
    if size > 1 << 28 {
        return Ok(None);
    }
    let mut summary = vec![0u8; size];
    file.seek(SeekFrom::Start(summary_start))
        .and_then(|_| file.read_exact(&mut summary))
        .map_err(|e| BagError::io(path, e))?;
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels = Vec::new();
    let mut counts = None;
    let mut rest = &summary[..];
    while rest.len() >= 9 {
        let opcode = rest[0];
        let n = u64::from_le_bytes(rest[1..9].try_into().unwrap_or_default()) as usize;
        let Some(body) = rest.get(9..9usize.saturating_add(n)) else {
            return Ok(None);
        };
        rest = &rest[9 + n..];
        match mcap::parse_record(opcode, body) {
            Ok(Record::Schema { header, .. }) => {
                schemas.insert(header.id, header.name);
            }
            Ok(Record::Channel(c)) => channels.push(c),
            Ok(Record::Statistics(s)) => counts = Some(s.channel_message_counts),
            Ok(_) => {}
            Err(_) => return Ok(None),
        }
    }
    let Some(counts) = counts else {
        return Ok(None);
    };
    let mut topics: Vec<Topic> = Vec::new();
    for c in channels {
        let type_name = schemas.get(&c.schema_id).cloned().unwrap_or_default();
        let i = topic_index(&mut topics, &c.topic, &type_name, &c.message_encoding);
        topics[i].count += counts.get(&c.id).copied().unwrap_or(0);
    }
    Ok(Some(topics))
}

fn sqlite_error(path: &Path, e: rusqlite::Error) -> BagError {
    BagError::Storage {
        path: path.to_path_buf(),
        why: e.to_string(),
    }
}

fn open_sqlite(path: &Path) -> Result<rusqlite::Connection, BagError> {
    rusqlite::Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|e| sqlite_error(path, e))
}

/// rosbag2's sqlite3 storage: a `topics` table (`id`, `name`, `type`,
/// `serialization_format`) and a `messages` table (`topic_id`, `timestamp`, `data`).
fn sqlite_topics(path: &Path) -> Result<Vec<Topic>, BagError> {
    let db = open_sqlite(path)?;
    let mut statement = db
        .prepare(
            "SELECT t.name, t.type, t.serialization_format, \
             (SELECT COUNT(*) FROM messages m WHERE m.topic_id = t.id) FROM topics t ORDER BY t.id",
        )
        .map_err(|e| sqlite_error(path, e))?;
    let rows = statement
        .query_map([], |row| {
            Ok(Topic {
                name: row.get(0)?,
                type_name: row.get(1)?,
                encoding: row.get(2)?,
                count: row.get::<_, i64>(3)?.max(0) as u64,
            })
        })
        .map_err(|e| sqlite_error(path, e))?;
    rows.collect::<Result<Vec<_>, _>>()
        .map_err(|e| sqlite_error(path, e))
}

fn read_sqlite(
    path: &Path,
    topics: &mut Vec<Topic>,
    visit: &mut dyn FnMut(RawMessage) -> ControlFlow<()>,
    progress: &mut dyn FnMut(u64),
) -> Result<ReadEnd, BagError> {
    let db = open_sqlite(path)?;
    let mut by_id: HashMap<i64, usize> = HashMap::new();
    {
        let mut statement = db
            .prepare("SELECT id, name, type, serialization_format FROM topics")
            .map_err(|e| sqlite_error(path, e))?;
        let mut rows = statement.query([]).map_err(|e| sqlite_error(path, e))?;
        while let Some(row) = rows.next().map_err(|e| sqlite_error(path, e))? {
            let id: i64 = row.get(0).map_err(|e| sqlite_error(path, e))?;
            let name: String = row.get(1).map_err(|e| sqlite_error(path, e))?;
            let type_name: String = row.get(2).map_err(|e| sqlite_error(path, e))?;
            let encoding: String = row.get(3).map_err(|e| sqlite_error(path, e))?;
            by_id.insert(id, topic_index(topics, &name, &type_name, &encoding));
        }
    }
    // Storage (row id) order is the order of recording; no sort, no memory for one.
    let mut statement = db
        .prepare("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
        .map_err(|e| sqlite_error(path, e))?;
    let mut rows = statement.query([]).map_err(|e| sqlite_error(path, e))?;
    let mut read_bytes: u64 = 0;
    let mut last_reported: u64 = 0;
    loop {
        let row = match rows.next() {
            Ok(Some(row)) => row,
            Ok(None) => break,
            Err(e) => {
                return Ok(ReadEnd::Truncated {
                    at_byte: read_bytes,
                    why: e.to_string(),
                });
            }
        };
        let topic_id: i64 = row.get(0).map_err(|e| sqlite_error(path, e))?;
        let stamp: i64 = row.get(1).map_err(|e| sqlite_error(path, e))?;
        let data = row.get_ref(2).map_err(|e| sqlite_error(path, e))?;
        let data = data.as_blob().map_err(|e| BagError::Storage {
            path: path.to_path_buf(),
            why: format!("a message's data is not a blob: {e}"),
        })?;
        let Some(&topic) = by_id.get(&topic_id) else {
            return Err(BagError::Storage {
                path: path.to_path_buf(),
                why: format!("a message names topic id {topic_id}, which the topics table lacks"),
            });
        };
        if let Some(t) = topics.get_mut(topic) {
            t.count += 1;
        }
        read_bytes += data.len() as u64;
        let message = RawMessage {
            topic,
            log_time_ns: stamp.max(0) as u64,
            data,
        };
        if visit(message).is_break() {
            return Ok(ReadEnd::Stopped);
        }
        if read_bytes - last_reported >= 1 << 22 {
            progress(read_bytes);
            last_reported = read_bytes;
        }
    }
    progress(read_bytes);
    Ok(ReadEnd::Complete)
}
