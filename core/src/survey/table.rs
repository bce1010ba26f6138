//! A CSV table with a header row, read whole, whose every accessor reports errors with
//! the file, the line and the column. Columns may come in any order; an empty cell is
//! an absent value.

use crate::error::{FormatError, Location, Result};
use std::path::{Path, PathBuf};

pub(crate) struct Table {
    pub path: PathBuf,
    headers: Vec<String>,
    pub rows: Vec<Row>,
}

pub(crate) struct Row {
    pub line: u64,
    fields: Vec<String>,
}

/// A column looked up once in the header: `None` when the file does not have it.
#[derive(Clone, Copy)]
pub(crate) struct Col {
    pub name: &'static str,
    index: Option<usize>,
}

impl Table {
    pub fn read(path: &Path) -> Result<Table> {
        let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
        Self::parse(path, &bytes)
    }

    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Table> {
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .trim(csv::Trim::All)
            .flexible(false)
            .from_reader(bytes);
        let csv_error = |e: csv::Error| {
            let line = e.position().map(|p| p.line()).unwrap_or(0);
            let message = match e.kind() {
                csv::ErrorKind::UnequalLengths {
                    expected_len, len, ..
                } => {
                    format!("expected {expected_len} fields as in the header, found {len}")
                }
                csv::ErrorKind::Utf8 { .. } => "not valid UTF-8".to_string(),
                _ => e.to_string(),
            };
            FormatError::invalid(Location::line(path, line), message)
        };
        let headers: Vec<String> = reader
            .headers()
            .map_err(csv_error)?
            .iter()
            .map(|h| h.trim_start_matches('\u{feff}').to_string())
            .collect();
        if headers.iter().all(|h| h.is_empty()) {
            return Err(FormatError::invalid(
                Location::line(path, 1),
                "missing header row",
            ));
        }
        for (i, h) in headers.iter().enumerate() {
            if headers[..i].contains(h) {
                return Err(FormatError::invalid(
                    Location::field(path, Some(1), h.clone()),
                    "column appears twice in the header",
                ));
            }
        }
        let mut rows = Vec::new();
        for record in reader.records() {
            let record = record.map_err(csv_error)?;
            let line = record.position().map(|p| p.line()).unwrap_or(0);
            if record.iter().all(|f| f.is_empty()) {
                continue;
            }
            // Ids, names and paths are one line of printable text: a quoted cell
            // holding a line break or a control character is a broken file, not a name.
            for (field, header) in record.iter().zip(&headers) {
                if let Some(c) = field.chars().find(|c| c.is_control()) {
                    return Err(FormatError::invalid(
                        Location::field(path, Some(line), header.clone()),
                        format!(
                            "the cell holds a control character ({}): `{}`",
                            c.escape_default(),
                            crate::error::shorten(field, 40)
                        ),
                    ));
                }
            }
            rows.push(Row {
                line,
                fields: record.iter().map(str::to_string).collect(),
            });
        }
        Ok(Table {
            path: path.to_path_buf(),
            headers,
            rows,
        })
    }

    pub fn col(&self, name: &'static str) -> Col {
        Col {
            name,
            index: self.headers.iter().position(|h| h == name),
        }
    }

    pub fn required(&self, name: &'static str) -> Result<Col> {
        let col = self.col(name);
        if col.index.is_none() {
            return Err(FormatError::invalid(
                Location::field(&self.path, Some(1), name),
                format!(
                    "required column is missing (header has: {})",
                    self.headers
                        .iter()
                        .map(|h| crate::error::shorten(h, 40))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        Ok(col)
    }

    pub fn loc(&self, row: &Row, col: &str) -> Location {
        Location::field(&self.path, Some(row.line), col)
    }

    pub fn err(&self, row: &Row, col: &str, message: impl Into<String>) -> FormatError {
        FormatError::invalid(self.loc(row, col), message)
    }

    /// The cell's text, `None` when the column is absent or the cell empty.
    pub fn str<'a>(&self, row: &'a Row, col: Col) -> Option<&'a str> {
        let s = row.fields.get(col.index?)?.as_str();
        (!s.is_empty()).then_some(s)
    }

    pub fn req_str<'a>(&self, row: &'a Row, col: Col) -> Result<&'a str> {
        self.str(row, col)
            .ok_or_else(|| self.err(row, col.name, "value is required but empty"))
    }

    /// The cell as a number, `None` when absent; a number outside its column's
    /// physical range (see [`range_of`]) is an error.
    pub fn f64(&self, row: &Row, col: Col) -> Result<Option<f64>> {
        let Some(s) = self.str(row, col) else {
            return Ok(None);
        };
        let shown = crate::error::shorten(s, 40);
        let v = match s.parse::<f64>() {
            Ok(v) if v.is_finite() => v,
            Ok(_) => {
                return Err(self.err(row, col.name, format!("`{shown}` is not a finite number")));
            }
            Err(_) => {
                return Err(self.err(row, col.name, format!("expected a number, found `{shown}`")));
            }
        };
        if let Some(range) = range_of(col.name)
            && !(range.min..=range.max).contains(&v)
        {
            return Err(self.err(
                row,
                col.name,
                format!(
                    "{shown} is outside the plausible range of {}: {} to {} {}",
                    range.what, range.min, range.max, range.unit
                ),
            ));
        }
        Ok(Some(v))
    }

    pub fn req_f64(&self, row: &Row, col: Col) -> Result<f64> {
        self.f64(row, col)?
            .ok_or_else(|| self.err(row, col.name, "number is required but empty"))
    }

    /// A group of columns that must be all present or all absent (`x,y,theta`).
    /// Columns in `optional` may be empty even when the others are given.
    pub fn group<const N: usize>(
        &self,
        row: &Row,
        cols: [Col; N],
        optional: &[&str],
    ) -> Result<Option<[Option<f64>; N]>> {
        let mut values = [None; N];
        for (v, c) in values.iter_mut().zip(cols.iter()) {
            *v = self.f64(row, *c)?;
        }
        if values.iter().all(Option::is_none) {
            return Ok(None);
        }
        for (v, c) in values.iter().zip(cols.iter()) {
            if v.is_none() && !optional.contains(&c.name) {
                let given: Vec<&str> = values
                    .iter()
                    .zip(cols.iter())
                    .filter(|(v, _)| v.is_some())
                    .map(|(_, c)| c.name)
                    .collect();
                return Err(self.err(
                    row,
                    c.name,
                    format!("value is missing while {} is given", given.join(", ")),
                ));
            }
        }
        Ok(Some(values))
    }
}

/// The physical range a numeric survey column must lie in, checked as it is read, so
/// that one absurd but finite number cannot size an allocation or a search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    pub min: f64,
    pub max: f64,
    pub unit: &'static str,
    pub what: &'static str,
}

/// World and odometry coordinates: 10 000 km either way holds any local mine grid and
/// projected coordinates such as UTM northings.
const COORDINATE: Range = Range {
    min: -1e7,
    max: 1e7,
    unit: "m",
    what: "a coordinate",
};
/// Headings may be unwrapped (odometry that has turned many times).
const HEADING: Range = Range {
    min: -1e4,
    max: 1e4,
    unit: "rad",
    what: "a heading",
};
const ELEVATION: Range = Range {
    min: -1e5,
    max: 1e5,
    unit: "m",
    what: "an elevation",
};

/// The documented range of every numeric column of the survey's CSV files, by name
/// (a name means the same in every file); `None` for columns without one.
pub fn range_of(column: &str) -> Option<Range> {
    Some(match column {
        "x" | "y" | "odom_x" | "odom_y" | "coarse_x" | "coarse_y" | "gt_x" | "gt_y" | "grid_e"
        | "grid_n" => COORDINATE,
        "theta" | "odom_theta" | "coarse_theta" | "gt_theta" => HEADING,
        "z" | "z_min" | "z_max" | "gt_z" | "grid_z" => ELEVATION,
        // Seconds: Unix time in seconds is about 1.7e9; nanoseconds are refused.
        "time_s" => Range {
            min: -1e11,
            max: 1e11,
            unit: "s",
            what: "a time",
        },
        "coarse_sigma_axial_m" | "coarse_sigma_traverse_m" => Range {
            min: 0.0,
            max: 1e3,
            unit: "m",
            what: "a position sigma",
        },
        "coarse_sigma_theta_rad" => Range {
            min: 0.0,
            max: std::f64::consts::PI,
            unit: "rad",
            what: "a heading sigma",
        },
        "normal_x" | "normal_y" => Range {
            min: -1e3,
            max: 1e3,
            unit: "",
            what: "a wall normal component",
        },
        "width_m" => Range {
            min: 0.0,
            max: 1e3,
            unit: "m",
            what: "a gallery width",
        },
        "size_m" => Range {
            min: 0.0,
            max: 10.0,
            unit: "m",
            what: "a marker size",
        },
        // Received power: radios report about -120 to 0 dBm.
        "rssi_dbm" | "rssi_d0_dbm" => Range {
            min: -150.0,
            max: 30.0,
            unit: "dBm",
            what: "a received power",
        },
        "eta" => Range {
            min: 0.0,
            max: 10.0,
            unit: "",
            what: "a path-loss exponent",
        },
        _ => return None,
    })
}

/// Writes a CSV file from a header and rows of already formatted cells.
pub(crate) fn write_csv(
    path: &Path,
    header: &[&str],
    rows: impl IntoIterator<Item = Vec<String>>,
) -> Result<()> {
    let mut out = String::new();
    out.push_str(&header.join(","));
    out.push('\n');
    for row in rows {
        let cells: Vec<String> = row.into_iter().map(|c| quote(&c)).collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    crate::io::write_atomic(path, out.as_bytes())
}

fn quote(cell: &str) -> String {
    if cell.contains([',', '"', '\n', '\r']) || cell.starts_with(' ') || cell.ends_with(' ') {
        format!("\"{}\"", cell.replace('"', "\"\""))
    } else {
        cell.to_string()
    }
}

/// Formats an optional number: empty when absent.
pub(crate) fn num(v: Option<f64>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_line_and_column() {
        let t = Table::parse(Path::new("f.csv"), b"a,b\n1,2\n3,x\n").unwrap();
        let b = t.required("b").unwrap();
        assert_eq!(t.req_f64(&t.rows[0], b).unwrap(), 2.0);
        let e = t.req_f64(&t.rows[1], b).unwrap_err().to_string();
        assert_eq!(e, "f.csv:3: `b`: expected a number, found `x`");
        let e = t.required("c").err().unwrap().to_string();
        assert!(
            e.starts_with("f.csv:1: `c`: required column is missing"),
            "{e}"
        );
    }

    #[test]
    fn non_finite_and_ragged_rows() {
        let t = Table::parse(Path::new("f.csv"), b"a\nnan\ninf\n").unwrap();
        let a = t.col("a");
        assert!(
            t.f64(&t.rows[0], a)
                .unwrap_err()
                .to_string()
                .contains("not a finite number")
        );
        let e = Table::parse(Path::new("f.csv"), b"a,b\n1,2\n3\n")
            .err()
            .unwrap()
            .to_string();
        assert!(e.starts_with("f.csv:3:"), "{e}");
    }

    #[test]
    fn groups_all_or_nothing() {
        let t = Table::parse(Path::new("f.csv"), b"x,y,theta,id\n1,2,,a\n,,,b\n1,,3,c\n").unwrap();
        let cols = [t.col("x"), t.col("y"), t.col("theta")];
        assert_eq!(
            t.group(&t.rows[0], cols, &["theta"]).unwrap(),
            Some([Some(1.0), Some(2.0), None])
        );
        assert!(t.group(&t.rows[0], cols, &[]).is_err());
        assert_eq!(t.group(&t.rows[1], cols, &[]).unwrap(), None);
        let e = t.group(&t.rows[2], cols, &[]).unwrap_err().to_string();
        assert!(
            e.contains("`y`: value is missing while x, theta is given"),
            "{e}"
        );
    }
}
