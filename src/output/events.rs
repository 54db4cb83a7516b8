//! TensorBoard event files: scalars as `tensorboard --logdir` and its event reader read them.
//!
//! A file is a sequence of TFRecords, each `length` (u64, little-endian), the masked CRC-32C
//! of those 8 bytes, `data`, the masked CRC-32C of `data` ([`record`]); each `data` is an
//! `Event` protocol buffer (`tensorboard/compat/proto/event.proto`): the first says the
//! file's version (`brain.Event:2`), the others hold a `Summary` of scalars at an env step,
//! with the wall-clock time they were measured at in `wall_time` (Unix seconds).
//!
//! The three messages are declared here with `prost`'s derive (their field numbers are the
//! proto files'), so no `.proto` compiler runs at build time; `crc32c` computes the
//! checksums. Scalars are `simple_value`s (32-bit floats), the form every TensorBoard
//! reads.

use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use prost::Message as _;

use super::error::ReportError;

/// Every event file's name starts with this (TensorBoard looks for `tfevents` in names).
pub const EVENT_FILE_PREFIX: &str = "events.out.tfevents.";

/// The version an event file states in its first event.
const FILE_VERSION: &str = "brain.Event:2";

/// `tensorflow.Event`, with the two payloads written here.
#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    what: Option<What>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
}

/// `tensorflow.Summary`: its repeated `value`.
#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`: a tag and, in its `value` oneof, a `simple_value` (a oneof
/// member is written even when it is 0, which a plain proto3 float would not be).
#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(oneof = "Kind", tags = "2")]
    kind: Option<Kind>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum Kind {
    #[prost(float, tag = "2")]
    SimpleValue(f32),
}

/// CRC-32C of `bytes`, masked as TFRecords store it: rotated right by 15 bits, plus
/// `0xa282ead8` (so a CRC over data that holds CRCs is not degenerate).
pub fn masked_crc32c(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// `data` framed as one TFRecord: length, its masked CRC, data, its masked CRC.
pub fn record(data: &[u8]) -> Vec<u8> {
    let length = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&length);
    out.extend_from_slice(&masked_crc32c(&length).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// The bytes of the event that opens a file (its version) at `wall_time`.
pub fn version_event(wall_time: f64) -> Vec<u8> {
    let what = Some(What::FileVersion(FILE_VERSION.into()));
    Event {
        wall_time,
        step: 0,
        what,
    }
    .encode_to_vec()
}

/// The bytes of an event of `scalars` (tag, value) at env step `step`, measured at
/// `wall_time` (Unix seconds).
pub fn scalar_event(step: u64, wall_time: f64, scalars: &[(String, f32)]) -> Vec<u8> {
    let value = scalars
        .iter()
        .map(|(tag, value)| SummaryValue {
            tag: tag.clone(),
            kind: Some(Kind::SimpleValue(*value)),
        })
        .collect();
    Event {
        wall_time,
        step: i64::try_from(step).unwrap_or(i64::MAX),
        what: Some(What::Summary(Summary { value })),
    }
    .encode_to_vec()
}

/// An event file being appended to; every event reaches the file (one `write`) before
/// [`scalars`](Self::scalars) returns, so a TensorBoard watching the folder sees it at once.
pub struct EventWriter {
    file: File,
    path: PathBuf,
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<unix seconds>.igoal.<pid>` (a new name even for
    /// the same process, with a counter after the pid) and writes its version event.
    pub fn create(dir: &Path, wall_time: f64) -> Result<Self, ReportError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| ReportError::Io {
                op: "create",
                path,
                source,
            }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let stem = format!(
            "{EVENT_FILE_PREFIX}{}.igoal.{}",
            wall_time.max(0.0) as u64,
            std::process::id()
        );
        let mut attempt = 0;
        let (file, path) = loop {
            let name = match attempt {
                0 => stem.clone(),
                n => format!("{stem}.{n}"),
            };
            let path = dir.join(name);
            match File::options().append(true).create_new(true).open(&path) {
                Ok(file) => break (file, path),
                Err(error) if error.kind() == std::io::ErrorKind::AlreadyExists => attempt += 1,
                Err(error) => return Err(io(path.as_path())(error)),
            }
        };
        let mut writer = EventWriter { file, path };
        writer.write(&version_event(wall_time))?;
        Ok(writer)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends an event of `scalars` at `step` (see [`scalar_event`]).
    pub fn scalars(
        &mut self,
        step: u64,
        wall_time: f64,
        scalars: &[(String, f32)],
    ) -> Result<(), ReportError> {
        self.write(&scalar_event(step, wall_time, scalars))
    }

    fn write(&mut self, event: &[u8]) -> Result<(), ReportError> {
        self.file
            .write_all(&record(event))
            .map_err(|source| ReportError::Io {
                op: "write",
                path: self.path.clone(),
                source,
            })
    }
}

/// One scalar of an event file, as [`read_scalars`] reads it back.
#[derive(Clone, Debug, PartialEq)]
pub struct Scalar {
    pub step: u64,
    pub wall_time: f64,
    pub tag: String,
    pub value: f32,
}

/// Reads an event file's scalars back, in file order, checking each record's framing and
/// both CRCs and that the file opens with its version event (the tests' reader; a
/// TensorBoard reads the same files).
pub fn read_scalars(path: &Path) -> Result<Vec<Scalar>, ReportError> {
    let bytes = std::fs::read(path).map_err(|source| ReportError::Io {
        op: "read",
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |at: usize, problem: &str| {
        ReportError::Table(format!(
            "{}: the record at byte {at} {problem}",
            path.display()
        ))
    };
    let crc = |bytes: &[u8]| u32::from_le_bytes(bytes.try_into().expect("4 bytes"));
    let mut scalars = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let rest = &bytes[at..];
        if rest.len() < 12 {
            return Err(bad(at, "is cut short in its header"));
        }
        let length = u64::from_le_bytes(rest[..8].try_into().expect("8 bytes"));
        if crc(&rest[8..12]) != masked_crc32c(&rest[..8]) {
            return Err(bad(at, "has a wrong length CRC"));
        }
        let end = usize::try_from(length)
            .ok()
            .and_then(|length| length.checked_add(16))
            .filter(|&end| end <= rest.len())
            .ok_or_else(|| bad(at, "is cut short in its data"))?;
        let data = &rest[12..end - 4];
        if crc(&rest[end - 4..end]) != masked_crc32c(data) {
            return Err(bad(at, "has a wrong data CRC"));
        }
        let event = Event::decode(data).map_err(|_| bad(at, "is not an Event"))?;
        match event.what {
            Some(What::FileVersion(version)) if at == 0 && version == FILE_VERSION => {}
            _ if at == 0 => return Err(bad(at, "is not the version event")),
            Some(What::Summary(summary)) => {
                for value in summary.value {
                    if let Some(Kind::SimpleValue(x)) = value.kind {
                        scalars.push(Scalar {
                            step: event.step.max(0) as u64,
                            wall_time: event.wall_time,
                            tag: value.tag,
                            value: x,
                        });
                    }
                }
            }
            _ => {}
        }
        at += end;
    }
    Ok(scalars)
}

/// The event files in `dir` (none when it does not exist), by name.
pub fn event_files(dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => {
            return Err(ReportError::Io {
                op: "read",
                path: dir.to_path_buf(),
                source,
            });
        }
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok().map(|entry| entry.path()))
        .filter(|path| {
            path.is_file()
                && path
                    .file_name()
                    .is_some_and(|name| name.to_string_lossy().starts_with(EVENT_FILE_PREFIX))
        })
        .collect();
    files.sort();
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|byte| format!("{byte:02x}")).collect()
    }

    #[test]
    fn crc32c_and_its_mask_match_known_values() {
        // CRC-32C's check value (RFC 3720, B.4); the masks are those of tensorboard's
        // own `masked_crc32c` (tensorboard 2.22, `compat/tensorflow_stub`).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(masked_crc32c(b"123456789"), 0xc78a_b0e5);
        assert_eq!(masked_crc32c(b""), 0xa282_ead8);
    }

    /// The bytes tensorboard 2.22's `RecordWriter` writes for the same events built with
    /// its own protobuf classes (`event_pb2.Event`, `summary_pb2.Summary`).
    #[test]
    fn records_are_byte_for_byte_tensorboards() {
        assert_eq!(
            hex(&record(&version_event(1.5))),
            "1800000000000000a37f4b2209000000000000f83f1a0d627261696e2e4576656e743a322a28646c"
        );
        let scalars = [
            ("success_rate/seed_0".to_string(), 0.0),
            ("success_rate/median".to_string(), 0.75),
        ];
        assert_eq!(
            hex(&record(&scalar_event(4000, 1766550000.25, &scalars))),
            "46000000000000007235b9a5090000107cda52da4110a01f2a380a1a0a13737563636573735f72\
             6174652f736565645f3015000000000a1a0a13737563636573735f726174652f6d656469616e15\
             0000403fa0eca518"
        );
    }
}
