//! Checkpoints: one seed's whole training state in one file, written atomically, so a run
//! killed at any point continues from its last checkpoint to the same bytes an
//! uninterrupted run writes.
//!
//! A component saves its mutable state into an [`Encoder`] and restores it from a
//! [`Decoder`] onto a copy built from the same config (buffers, shapes and constant
//! networks come from the config; only what training changed is stored). Random streams
//! are counter-based, so a stream is stored as its counter.
//!
//! The file (`checkpoints/seed-K.ckpt` in a run folder), little-endian:
//!
//! | field | bytes |
//! |---|---|
//! | magic `IGOALCKP` | 8 |
//! | format version ([`VERSION`]) | 4 |
//! | env id, config hash (each a u32 length and UTF-8) | varies |
//! | seed, env steps | 8 + 8 |
//! | payload length | 8 |
//! | payload (the [`Encoder`]'s bytes) | payload length |
//! | CRC-32 of everything after the version | 4 |
//!
//! A truncated file, a wrong checksum, another version, env or config are each a named
//! [`Error::Checkpoint`]. The file is replaced with [`crate::atomic_file`], so the previous
//! checkpoint stays whole until the next one is durable.
//!
//! SIGINT and SIGTERM (with [`install_signal_handlers`], which the CLI calls) only set a
//! flag; the training loop checks it between lockstep steps, writes checkpoints and stops.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};

use crate::error::{Error, Result};

/// The checkpoint file's magic bytes.
pub const MAGIC: &[u8; 8] = b"IGOALCKP";
/// The format version; a file of another version is refused, not misread.
pub const VERSION: u32 = 1;

/// A value stored as its little-endian bytes.
pub trait Plain: Copy + Default {
    const SIZE: usize;
    fn put(self, out: &mut Vec<u8>);
    fn get(bytes: &[u8]) -> Self;
}

macro_rules! plain_number {
    ($($ty:ty),*) => {$(
        impl Plain for $ty {
            const SIZE: usize = std::mem::size_of::<$ty>();
            fn put(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
            fn get(bytes: &[u8]) -> Self {
                <$ty>::from_le_bytes(bytes.try_into().expect("sized by SIZE"))
            }
        }
    )*};
}
plain_number!(u8, u32, u64, f32, f64);

impl Plain for bool {
    const SIZE: usize = 1;
    fn put(self, out: &mut Vec<u8>) {
        out.push(self as u8);
    }
    fn get(bytes: &[u8]) -> Self {
        bytes[0] != 0
    }
}

/// Builds a checkpoint's payload: named sections of numbers and slices.
#[derive(Default)]
pub struct Encoder {
    bytes: Vec<u8>,
}

impl Encoder {
    pub fn new() -> Self {
        Encoder::default()
    }

    /// Marks the start of a section; the decoder checks it, so a payload read in the wrong
    /// order is an error naming the section rather than garbage.
    pub fn section(&mut self, name: &str) {
        self.str(name);
    }

    pub fn value<T: Plain>(&mut self, value: T) {
        value.put(&mut self.bytes);
    }

    pub fn u64(&mut self, value: u64) {
        self.value(value);
    }

    pub fn str(&mut self, text: &str) {
        self.u64(text.len() as u64);
        self.bytes.extend_from_slice(text.as_bytes());
    }

    /// A length, then the values.
    pub fn slice<T: Plain>(&mut self, values: &[T]) {
        self.u64(values.len() as u64);
        self.bytes.reserve(values.len() * T::SIZE);
        for &value in values {
            value.put(&mut self.bytes);
        }
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.bytes
    }
}

/// Reads a payload written by an [`Encoder`] in the same order.
pub struct Decoder<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Decoder<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Decoder { bytes, at: 0 }
    }

    fn take(&mut self, len: usize, what: &str) -> Result<&'a [u8]> {
        let end = self
            .at
            .checked_add(len)
            .filter(|&end| end <= self.bytes.len());
        let Some(end) = end else {
            return Err(Error::Message(format!(
                "the payload ends inside {what} (at byte {} of {})",
                self.at,
                self.bytes.len()
            )));
        };
        let bytes = &self.bytes[self.at..end];
        self.at = end;
        Ok(bytes)
    }

    pub fn section(&mut self, name: &str) -> Result<()> {
        let found = self.str(name)?;
        if found != name {
            return Err(Error::Message(format!(
                "section `{name}` expected, `{found}` found"
            )));
        }
        Ok(())
    }

    pub fn value<T: Plain>(&mut self, what: &str) -> Result<T> {
        Ok(T::get(self.take(T::SIZE, what)?))
    }

    pub fn u64(&mut self, what: &str) -> Result<u64> {
        self.value(what)
    }

    pub fn str(&mut self, what: &str) -> Result<String> {
        let len = self.len(what)?;
        let bytes = self.take(len, what)?;
        String::from_utf8(bytes.to_vec())
            .map_err(|_| Error::Message(format!("{what} is not UTF-8")))
    }

    fn len(&mut self, what: &str) -> Result<usize> {
        let len = self.u64(what)?;
        usize::try_from(len).map_err(|_| Error::Message(format!("{what}: length {len}")))
    }

    /// Fills `out` with a slice that must have exactly its length (the shapes come from the
    /// config, so another length means another config or a damaged file).
    pub fn fill<T: Plain>(&mut self, what: &str, out: &mut [T]) -> Result<()> {
        let len = self.len(what)?;
        if len != out.len() {
            return Err(Error::Message(format!(
                "{what} holds {len} values where this run's config makes {}",
                out.len()
            )));
        }
        let bytes = self.take(len * T::SIZE, what)?;
        for (value, chunk) in out.iter_mut().zip(bytes.chunks_exact(T::SIZE)) {
            *value = T::get(chunk);
        }
        Ok(())
    }

    /// A slice of any length.
    pub fn vec<T: Plain>(&mut self, what: &str) -> Result<Vec<T>> {
        let len = self.len(what)?;
        let bytes = self.take(len.saturating_mul(T::SIZE), what)?;
        Ok(bytes.chunks_exact(T::SIZE).map(T::get).collect())
    }

    /// The bytes not read yet.
    pub fn remaining(&self) -> &'a [u8] {
        &self.bytes[self.at..]
    }

    /// An error unless every byte was read.
    pub fn finish(&self) -> Result<()> {
        if self.at != self.bytes.len() {
            return Err(Error::Message(format!(
                "{} bytes left after the last section",
                self.bytes.len() - self.at
            )));
        }
        Ok(())
    }
}

/// What a checkpoint file says about itself besides its payload.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Header {
    pub env_id: String,
    pub config_hash: String,
    pub seed: u64,
    pub env_steps: u64,
}

/// Checkpoints written by this process, for the test hook below.
static WRITTEN: AtomicU64 = AtomicU64::new(0);

/// The test hook: in a debug build, `IGOAL_TEST_ABORT_IN_CHECKPOINT=N` aborts the process
/// halfway through writing its N-th checkpoint (counted from 1), the way a kill during the
/// write would. Release builds ignore it.
fn abort_in_this_write() -> bool {
    let written = WRITTEN.fetch_add(1, Ordering::Relaxed) + 1;
    cfg!(debug_assertions)
        && std::env::var("IGOAL_TEST_ABORT_IN_CHECKPOINT")
            .ok()
            .and_then(|value| value.parse::<u64>().ok())
            == Some(written)
}

/// Writes a checkpoint file atomically (see the module docs).
pub fn write(path: &Path, header: &Header, payload: &[u8]) -> Result<()> {
    let mut head = Vec::new();
    for text in [&header.env_id, &header.config_hash] {
        head.extend_from_slice(&(text.len() as u32).to_le_bytes());
        head.extend_from_slice(text.as_bytes());
    }
    for value in [header.seed, header.env_steps, payload.len() as u64] {
        head.extend_from_slice(&value.to_le_bytes());
    }
    let mut crc = crc32fast::Hasher::new();
    crc.update(&head);
    crc.update(payload);
    let crc = crc.finalize();
    let abort = abort_in_this_write();
    crate::atomic_file::write_atomic_with(path, |file| {
        file.write_all(MAGIC)?;
        file.write_all(&VERSION.to_le_bytes())?;
        file.write_all(&head)?;
        if abort {
            file.write_all(&payload[..payload.len() / 2])?;
            file.flush()?;
            eprintln!("IGOAL_TEST_ABORT_IN_CHECKPOINT: aborting inside a checkpoint write");
            std::process::abort();
        }
        file.write_all(payload)?;
        file.write_all(&crc.to_le_bytes())
    })
    .map_err(|error| Error::io(path, error))
}

/// Reads and checks a checkpoint file: magic, version, length, checksum, then that it is
/// `expected`'s env and config. Returns its header and payload.
pub fn read(path: &Path, env_id: &str, config_hash: &str) -> Result<(Header, Vec<u8>)> {
    // The type first: a FIFO would block the read forever, a device read without end.
    let metadata = std::fs::metadata(path).map_err(|error| Error::io(path, error))?;
    if !metadata.is_file() {
        return Err(Error::Checkpoint {
            path: path.to_path_buf(),
            problem: format!(
                "it is {}, not a regular file; remove it (the seed then starts from step 0)",
                crate::atomic_file::file_kind(metadata.file_type())
            ),
        });
    }
    let bytes = std::fs::read(path).map_err(|error| Error::io(path, error))?;
    decode(path, &bytes, env_id, config_hash)
}

/// [`read`]'s checks on a checkpoint file's bytes (`path` names them in errors): every
/// length field is checked against the bytes present before anything is copied, so a
/// damaged length (2^60, say) is a named error, never an allocation.
pub fn decode(
    path: &Path,
    bytes: &[u8],
    env_id: &str,
    config_hash: &str,
) -> Result<(Header, Vec<u8>)> {
    let bad = |problem: String| Error::Checkpoint {
        path: path.to_path_buf(),
        problem,
    };
    let (header, payload_start, len) = parse_header(path, bytes)?;
    // A damaged length field may be any number: no overflow, just a mismatch.
    let expected_len = payload_start.saturating_add(len).saturating_add(4);
    if bytes.len() != expected_len {
        return Err(bad(format!(
            "truncated or overlong: the header promises {expected_len} bytes, the file has {}",
            bytes.len()
        )));
    }
    let stored = u32::from_le_bytes(bytes[expected_len - 4..].try_into().expect("4 bytes"));
    let actual = crc32fast::hash(&bytes[12..expected_len - 4]);
    if stored != actual {
        return Err(bad(format!(
            "checksum mismatch (stored {stored:08x}, computed {actual:08x}): the file is damaged"
        )));
    }
    if header.env_id != env_id {
        return Err(bad(format!(
            "it is a checkpoint of env `{}`, this run trains `{env_id}`",
            header.env_id
        )));
    }
    if header.config_hash != config_hash {
        return Err(bad(format!(
            "it was written under config hash {}, this run's config hashes to {config_hash}",
            header.config_hash
        )));
    }
    let payload = bytes[payload_start..expected_len - 4].to_vec();
    Ok((header, payload))
}

/// The header of a checkpoint file, read from its first bytes alone (the payload and its
/// checksum are [`read`]'s to check): what a run folder's other files need to know of a
/// checkpoint, such as the env steps it covers, without reading a whole replay buffer.
pub fn read_header(path: &Path) -> Result<Header> {
    use std::io::Read as _;
    let file = std::fs::File::open(path).map_err(|error| Error::io(path, error))?;
    let mut bytes = Vec::new();
    // Magic, version, two short strings and three numbers: far less than this.
    file.take(1 << 16)
        .read_to_end(&mut bytes)
        .map_err(|error| Error::io(path, error))?;
    Ok(parse_header(path, &bytes)?.0)
}

/// The header at the start of `bytes` (a checkpoint file or its beginning), where the
/// payload starts, and the payload length the header states.
fn parse_header(path: &Path, bytes: &[u8]) -> Result<(Header, usize, usize)> {
    let bad = |problem: String| Error::Checkpoint {
        path: path.to_path_buf(),
        problem,
    };
    if bytes.len() < 12 || &bytes[..8] != MAGIC {
        return Err(bad(format!(
            "not an igoal checkpoint ({} bytes, no `IGOALCKP` magic)",
            bytes.len()
        )));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(bad(format!(
            "format version {version}, this igoal reads version {VERSION}"
        )));
    }
    let mut head = Decoder::new(&bytes[12..]);
    let text = |head: &mut Decoder, what: &str| -> Result<String> {
        let len = head.value::<u32>(what)? as usize;
        let raw = head.take(len, what)?;
        String::from_utf8(raw.to_vec()).map_err(|_| Error::Message(format!("{what} is not UTF-8")))
    };
    let parsed = (|| -> Result<(Header, usize)> {
        let env = text(&mut head, "the env id")?;
        let hash = text(&mut head, "the config hash")?;
        let seed = head.u64("the seed")?;
        let env_steps = head.u64("the env steps")?;
        let len = head.u64("the payload length")? as usize;
        let header = Header {
            env_id: env,
            config_hash: hash,
            seed,
            env_steps,
        };
        Ok((header, len))
    })();
    let (header, len) = parsed.map_err(|error| bad(format!("truncated header: {error}")))?;
    Ok((header, 12 + head.at, len))
}

/// The signal that asked training to stop (0 while none has).
static STOP: AtomicUsize = AtomicUsize::new(0);

/// Whether a signal (not [`request_stop`]) has asked for a stop: the next one kills.
static SIGNALLED: AtomicBool = AtomicBool::new(false);

const SIGINT: usize = signal_hook::consts::SIGINT as usize;
const SIGTERM: usize = signal_hook::consts::SIGTERM as usize;

/// Whether a stop was asked for: the signal's name.
pub fn stop_requested() -> Option<&'static str> {
    match STOP.load(Ordering::Relaxed) {
        0 => None,
        SIGINT => Some("SIGINT"),
        SIGTERM => Some("SIGTERM"),
        _ => Some("a stop request"),
    }
}

/// Asks every training loop in the process to checkpoint and stop (what the signal
/// handler does; also for embedding code and tests).
pub fn request_stop(signal: i32) {
    STOP.store(signal as usize, Ordering::Relaxed);
}

/// Makes SIGINT and SIGTERM ask for a checkpoint and a stop instead of killing the process.
/// A second signal after the first kills as usual (the default action), so a stuck run can
/// still be stopped. Installs once per process; later calls do nothing.
pub fn install_signal_handlers() {
    #[cfg(unix)]
    {
        static INSTALL: std::sync::Once = std::sync::Once::new();
        INSTALL.call_once(|| {
            for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                // signal-hook runs a signal's actions in the order registered: the default
                // action if a signal came before, then the two flags (atomic stores only).
                let installed = signal_hook::flag::register_conditional_default(signal, &SIGNALLED)
                    .and_then(|_| signal_hook::flag::register_usize(signal, &STOP, signal as usize))
                    .and_then(|_| signal_hook::flag::register(signal, &SIGNALLED));
                if let Err(error) = installed {
                    // Without the handler a signal still kills; training just cannot
                    // checkpoint on it.
                    eprintln!("warning: no SIGINT/SIGTERM handler ({error}); a signal kills without a checkpoint");
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            env_id: "digitflip:4,2".into(),
            config_hash: "abc".into(),
            seed: 3,
            env_steps: 800,
        }
    }

    fn written(name: &str) -> (std::path::PathBuf, Vec<u8>) {
        let dir = std::env::temp_dir().join(format!("igoal-ckpt-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = dir.join("seed-3.ckpt");
        let mut encoder = Encoder::new();
        encoder.section("numbers");
        encoder.slice(&[1.5f32, -2.0]);
        encoder.u64(7);
        write(&path, &header(), &encoder.into_bytes()).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        (path, bytes)
    }

    #[test]
    fn round_trip() {
        let (path, _) = written("round-trip");
        let (read_header, payload) = read(&path, "digitflip:4,2", "abc").unwrap();
        assert_eq!(read_header, header());
        let mut decoder = Decoder::new(&payload);
        decoder.section("numbers").unwrap();
        let mut values = [0f32; 2];
        decoder.fill("values", &mut values).unwrap();
        assert_eq!(values, [1.5, -2.0]);
        assert_eq!(decoder.u64("seven").unwrap(), 7);
        decoder.finish().unwrap();
        let mut short = [0f32; 3];
        let mut decoder = Decoder::new(&payload);
        decoder.section("numbers").unwrap();
        let error = decoder.fill("values", &mut short).unwrap_err().to_string();
        assert!(error.contains("holds 2 values"), "{error}");
    }

    #[test]
    fn damage_is_named() {
        let (path, bytes) = written("damage");
        let check = |bytes: &[u8], expected: &str| {
            std::fs::write(&path, bytes).unwrap();
            let error = read(&path, "digitflip:4,2", "abc").unwrap_err().to_string();
            assert!(error.contains(expected), "{error}");
            assert!(error.contains("seed-3.ckpt"), "{error}");
        };
        check(&bytes[..bytes.len() - 3], "truncated");
        check(&bytes[..20], "truncated");
        let mut flipped = bytes.clone();
        let at = flipped.len() - 10;
        flipped[at] ^= 1;
        check(&flipped, "checksum mismatch");
        // The payload length field (after the magic, the version, the env id, the config
        // hash, the seed and the env steps) set to the largest number.
        let mut length = bytes.clone();
        let at = 12 + 4 + "digitflip:4,2".len() + 4 + "abc".len() + 8 + 8;
        length[at..at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
        check(&length, "truncated or overlong");
        let mut version = bytes.clone();
        version[8] = 9;
        check(&version, "format version 9");
        check(b"hello world, not a checkpoint", "not an igoal checkpoint");
        std::fs::write(&path, &bytes).unwrap();
        let error = read(&path, "bitflip:5", "abc").unwrap_err().to_string();
        assert!(error.contains("env `digitflip:4,2`"), "{error}");
        let error = read(&path, "digitflip:4,2", "xyz").unwrap_err().to_string();
        assert!(error.contains("config hash abc"), "{error}");
    }
}
