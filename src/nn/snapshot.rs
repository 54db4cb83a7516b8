//! Network snapshots as safetensors files (frozen IGOAL adversaries, checkpoints).
//!
//! File contract, readable from Python with `safetensors.safe_open(path, "pt")`:
//!
//! | tensor             | dtype | shape               |
//! |--------------------|-------|---------------------|
//! | `layers.{i}.weight`| F32   | `[outputs, inputs]` |
//! | `layers.{i}.bias`  | F32   | `[outputs]`         |
//!
//! Values are little-endian, so a PyTorch `nn.Sequential` of `nn.Linear` layers loads them
//! with a key rename. `layer_sizes` ends in the number of Q-values `n` for both heads; a
//! dueling network's last tensors are `[n + 1, inputs]` and `[n + 1]`, row 0 the state
//! value `V` and rows `1..=n` the advantages, combined as `Q_a = V + A_a - mean A` (see
//! [`Head`]). A reader that predates the `head` key refuses such a file with a shape
//! mismatch rather than misreading it. The `__metadata__` header (string to string, as safetensors
//! requires) holds:
//!
//! | key              | value                                          |
//! |------------------|------------------------------------------------|
//! | `format`         | `igoal.nn.mlp`                                 |
//! | `format_version` | `1`                                            |
//! | `activation`     | `relu` (hidden layers; the output is linear)   |
//! | `layer_sizes`    | JSON array, e.g. `[45,64,64,2]`                |
//! | `head`           | `plain` or `dueling`; absent reads as `plain`  |
//! | `value_stream`   | `separate`, only then; absent reads as `shared`|
//! | `env_id`         | environment registry id                        |
//! | `training_step`  | decimal `u64`                                  |
//! | `config_hash`    | free string                                    |
//! | `extra.{key}`    | one per entry of [`SnapshotMeta::extras`]      |
//! | `checksum_crc32` | CRC-32 (IEEE) of the tensor data, 8 hex digits |
//!
//! A separate value stream ([`ValueStream::Separate`]) is stored as the dueling network of
//! doubled hidden widths it is, so a reader that ignores `value_stream` computes its
//! Q-values exactly; loading one checks that the weights off its blocks are zero and
//! gives back a network that trains as two streams.
//!
//! Loading checks `checksum_crc32` against the data after every other check, so weights
//! changed after saving (a flipped byte that is still a finite number) are an
//! [`NnError::Corrupt`] instead of a network that silently acts differently. Files written
//! before the key existed load with one warning on stderr per process.
//!
//! Saving writes a temporary file in the target directory, syncs it and renames it over the
//! target, so a crash leaves either the old snapshot or the new one, never half of one.
//! Loading checks everything and turns every defect into an [`NnError`] naming the file.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::{Dtype, Metadata, SafeTensorError, SafeTensors, TensorInfo};

use super::{Head, Mlp, NnError, ValueStream};
use crate::config_enum::ConfigName;
use strum::VariantNames;

const FORMAT: &str = "igoal.nn.mlp";
const FORMAT_VERSION: &str = "1";
const ACTIVATION: &str = "relu";
const EXTRA_PREFIX: &str = "extra.";
const CHECKSUM_KEY: &str = "checksum_crc32";

/// Whether a snapshot without a checksum has been reported in this process.
static WARNED_NO_CHECKSUM: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

/// The checksum of a snapshot's tensor data, as written in [`CHECKSUM_KEY`].
fn checksum(data: &[u8]) -> String {
    format!("{:08x}", crc32fast::hash(data))
}

/// What a snapshot records besides the weights.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SnapshotMeta {
    /// Widths from input to output; must equal the saved network's.
    pub layer_sizes: Vec<usize>,
    /// The network's head; must equal the saved network's. Files without the `head` key
    /// (older snapshots) read as [`Head::Plain`].
    pub head: Head,
    /// Where a dueling head's `V` comes from; must equal the saved network's. Written only
    /// when [`ValueStream::Separate`]; files without the key read as shared.
    pub value_stream: ValueStream,
    /// Registry id of the environment the network was trained on.
    pub env_id: String,
    /// Training step at which the snapshot was taken.
    pub training_step: u64,
    /// Hash of the training configuration, to tell runs apart.
    pub config_hash: String,
    /// Free-form entries (seed, algorithm, git commit, ...).
    pub extras: BTreeMap<String, String>,
}

impl SnapshotMeta {
    /// Metadata for `network`, with its layer sizes and head filled in and no extras.
    pub fn for_network(
        network: &Mlp,
        env_id: impl Into<String>,
        training_step: u64,
        config_hash: impl Into<String>,
    ) -> Self {
        Self {
            layer_sizes: network.layer_sizes().to_vec(),
            head: network.head(),
            value_stream: network.value_stream(),
            env_id: env_id.into(),
            training_step,
            config_hash: config_hash.into(),
            extras: BTreeMap::new(),
        }
    }

    /// The `__metadata__` entries ([`encode`] writes them in key order).
    fn to_header(&self) -> HashMap<String, String> {
        let mut header = HashMap::new();
        header.insert("format".into(), FORMAT.into());
        header.insert("format_version".into(), FORMAT_VERSION.into());
        header.insert("activation".into(), ACTIVATION.into());
        header.insert(
            "layer_sizes".into(),
            serde_json::to_string(&self.layer_sizes).expect("a list of integers serializes"),
        );
        header.insert("head".into(), self.head.name().into());
        if !self.value_stream.is_shared() {
            header.insert("value_stream".into(), self.value_stream.name().into());
        }
        header.insert("env_id".into(), self.env_id.clone());
        header.insert("training_step".into(), self.training_step.to_string());
        header.insert("config_hash".into(), self.config_hash.clone());
        for (key, value) in &self.extras {
            header.insert(format!("{EXTRA_PREFIX}{key}"), value.clone());
        }
        header
    }

    fn from_header(path: &Path, header: &HashMap<String, String>) -> Result<Self, NnError> {
        let invalid = |key: &str, reason: String| NnError::InvalidMetadata {
            path: path.to_path_buf(),
            key: key.to_string(),
            reason,
        };
        let get = |key: &str| {
            header
                .get(key)
                .ok_or_else(|| invalid(key, "missing".into()))
        };
        for (key, expected, hint) in [
            ("format", FORMAT, "not an igoal network snapshot"),
            (
                "format_version",
                FORMAT_VERSION,
                "the only version this build reads",
            ),
            (
                "activation",
                ACTIVATION,
                "the only activation igoal's networks use",
            ),
        ] {
            let found = get(key)?;
            if found != expected {
                return Err(invalid(
                    key,
                    format!("is {found:?}, expected {expected:?}: {hint}"),
                ));
            }
        }
        let layer_sizes: Vec<usize> =
            serde_json::from_str(get("layer_sizes")?).map_err(|error| {
                invalid(
                    "layer_sizes",
                    format!("is not a JSON list of sizes: {error}"),
                )
            })?;
        let head = match header.get("head") {
            None => Head::Plain,
            Some(name) => name.parse::<Head>().map_err(|_| {
                invalid(
                    "head",
                    format!("is {name:?}; expected one of {}", Head::VARIANTS.join(", ")),
                )
            })?,
        };
        let value_stream = match header.get("value_stream") {
            None => ValueStream::Shared,
            Some(name) => name.parse::<ValueStream>().map_err(|_| {
                invalid(
                    "value_stream",
                    format!(
                        "is {name:?}; expected one of {}",
                        ValueStream::VARIANTS.join(", ")
                    ),
                )
            })?,
        };
        let training_step = get("training_step")?.parse::<u64>().map_err(|error| {
            invalid(
                "training_step",
                format!("is not an unsigned integer: {error}"),
            )
        })?;
        let extras = header
            .iter()
            .filter_map(|(key, value)| {
                key.strip_prefix(EXTRA_PREFIX)
                    .map(|key| (key.to_string(), value.clone()))
            })
            .collect();
        Ok(Self {
            layer_sizes,
            head,
            value_stream,
            env_id: get("env_id")?.clone(),
            training_step,
            config_hash: get("config_hash")?.clone(),
            extras,
        })
    }
}

/// What [`load_expect`] requires of a snapshot before handing it out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SnapshotExpectation<'a> {
    /// Required layer sizes, or `None` for any.
    pub layer_sizes: Option<&'a [usize]>,
    /// Required environment id, or `None` for any.
    pub env_id: Option<&'a str>,
}

/// Writes `network` and `meta` to `path` atomically (temporary file, sync, rename).
///
/// Refuses networks with NaN or infinite weights: such a snapshot could never act, and
/// refusing here points at the training step that diverged.
pub fn save(path: impl AsRef<Path>, network: &Mlp, meta: &SnapshotMeta) -> Result<(), NnError> {
    let path = path.as_ref();
    if meta.layer_sizes != network.layer_sizes() {
        return Err(NnError::InvalidMetadata {
            path: path.to_path_buf(),
            key: "layer_sizes".into(),
            reason: format!(
                "meta says {:?} but the network is {:?}; build the meta with SnapshotMeta::for_network",
                meta.layer_sizes,
                network.layer_sizes()
            ),
        });
    }
    if meta.head != network.head() {
        return Err(NnError::InvalidMetadata {
            path: path.to_path_buf(),
            key: "head".into(),
            reason: format!(
                "meta says {} but the network's head is {}; build the meta with SnapshotMeta::for_network",
                meta.head,
                network.head()
            ),
        });
    }
    if meta.value_stream != network.value_stream() {
        return Err(NnError::InvalidMetadata {
            path: path.to_path_buf(),
            key: "value_stream".into(),
            reason: format!(
                "meta says {} but the network's value stream is {}; build the meta with SnapshotMeta::for_network",
                meta.value_stream,
                network.value_stream()
            ),
        });
    }
    if let Some(index) = network.first_non_finite() {
        let (name, offset) = tensor_at(network, index);
        return Err(NnError::NonFiniteWeight {
            path: path.to_path_buf(),
            tensor: name,
            index: offset,
            value: network.parameters()[index],
        });
    }
    let bytes = encode(network, meta).map_err(|error| NnError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("could not serialize: {error}"),
    })?;
    write_atomically(path, &bytes)
}

/// Reads a snapshot and rebuilds the exact network that was saved. The path's type is
/// checked before it is opened: anything but a regular file (after symlinks) is
/// [`NnError::NotAFile`].
pub fn load(path: impl AsRef<Path>) -> Result<(Mlp, SnapshotMeta), NnError> {
    let path = path.as_ref();
    let metadata = std::fs::metadata(path).map_err(|source| NnError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if !metadata.is_file() {
        return Err(NnError::NotAFile {
            path: path.to_path_buf(),
            kind: crate::atomic_file::file_kind(metadata.file_type()),
        });
    }
    // The bound before the read: a huge file named as a snapshot is not read whole.
    if metadata.len() > MAX_SNAPSHOT_BYTES {
        return Err(NnError::Corrupt {
            path: path.to_path_buf(),
            reason: format!(
                "{} bytes, more than the {MAX_SNAPSHOT_BYTES} a snapshot may hold (2^28 f32 \
                 parameters and a header); it is not a snapshot igoal wrote",
                metadata.len()
            ),
        });
    }
    let bytes = crate::atomic_file::read_regular(path, MAX_SNAPSHOT_BYTES).map_err(|source| {
        NnError::Io {
            path: path.to_path_buf(),
            source,
        }
    })?;
    decode(path, &bytes)
}

/// The most bytes [`load`] reads (1 GiB: 2^28 f32 parameters, four times the largest
/// network a run config may ask for, plus its header); a larger file is refused unread.
pub const MAX_SNAPSHOT_BYTES: u64 = 1 << 30;

/// [`load`]'s decoder on bytes already read (`path` names them in errors): for fuzzing
/// and for callers that hold a snapshot in memory.
pub fn decode_bytes(path: &Path, bytes: &[u8]) -> Result<(Mlp, SnapshotMeta), NnError> {
    decode(path, bytes)
}

/// [`load`], then checks the architecture and environment against `expectation`.
pub fn load_expect(
    path: impl AsRef<Path>,
    expectation: SnapshotExpectation<'_>,
) -> Result<(Mlp, SnapshotMeta), NnError> {
    let path = path.as_ref();
    let (network, meta) = load(path)?;
    if let Some(expected) = expectation.layer_sizes
        && expected != network.layer_sizes()
    {
        return Err(NnError::SnapshotArchitectureMismatch {
            path: path.to_path_buf(),
            expected: expected.to_vec(),
            found: network.layer_sizes().to_vec(),
        });
    }
    if let Some(expected) = expectation.env_id
        && expected != meta.env_id
    {
        return Err(NnError::EnvMismatch {
            path: path.to_path_buf(),
            expected: expected.to_string(),
            found: meta.env_id.clone(),
        });
    }
    Ok((network, meta))
}

fn weight_name(layer: usize) -> String {
    format!("layers.{layer}.weight")
}

fn bias_name(layer: usize) -> String {
    format!("layers.{layer}.bias")
}

/// Tensor name and offset inside it of flat parameter `index`.
fn tensor_at(network: &Mlp, index: usize) -> (String, usize) {
    let mut start = 0;
    for layer in 0..network.layer_count() {
        let weights = network.weight(layer).len();
        if index < start + weights {
            return (weight_name(layer), index - start);
        }
        start += weights;
        let biases = network.bias(layer).len();
        if index < start + biases {
            return (bias_name(layer), index - start);
        }
        start += biases;
    }
    unreachable!("index {index} is past the parameters")
}

/// The file's bytes: safetensors' own header type ([`Metadata`], which checks the offsets),
/// then the tensors in layer order. The header goes through a `serde_json::Value`, whose
/// objects are sorted maps: `safetensors::serialize` writes the metadata in its
/// `HashMap`'s per-process random order, and this way the same network and meta always
/// give the same bytes.
fn encode(network: &Mlp, meta: &SnapshotMeta) -> Result<Vec<u8>, SafeTensorError> {
    let mut data = Vec::with_capacity(size_of_val(network.parameters()));
    let mut tensors = Vec::with_capacity(2 * network.layer_count());
    for layer in 0..network.layer_count() {
        let (inputs, outputs) = network.layer_shape(layer);
        for (name, shape, values) in [
            (
                weight_name(layer),
                vec![outputs, inputs],
                network.weight(layer),
            ),
            (bias_name(layer), vec![outputs], network.bias(layer)),
        ] {
            let start = data.len();
            data.extend(values.iter().flat_map(|value| value.to_le_bytes()));
            let data_offsets = (start, data.len());
            tensors.push((
                name,
                TensorInfo {
                    dtype: Dtype::F32,
                    shape,
                    data_offsets,
                },
            ));
        }
    }
    let mut entries = meta.to_header();
    entries.insert(CHECKSUM_KEY.into(), checksum(&data));
    let header = Metadata::new(Some(entries), tensors)?;
    let mut header = serde_json::to_vec(&serde_json::to_value(&header)?)?;
    // The format pads the header with spaces to a multiple of 8 bytes.
    header.resize(header.len().next_multiple_of(8), b' ');
    let mut bytes = Vec::with_capacity(8 + header.len() + data.len());
    bytes.extend((header.len() as u64).to_le_bytes());
    bytes.extend(header);
    bytes.extend(data);
    Ok(bytes)
}

fn decode(path: &Path, bytes: &[u8]) -> Result<(Mlp, SnapshotMeta), NnError> {
    let (header_length, header) =
        SafeTensors::read_metadata(bytes).map_err(|error| read_error(path, bytes, error))?;
    let entries = header
        .metadata()
        .as_ref()
        .ok_or_else(|| NnError::InvalidMetadata {
            path: path.to_path_buf(),
            key: "__metadata__".into(),
            reason: "missing: the file was not written by igoal's nn::save".into(),
        })?;
    let meta = SnapshotMeta::from_header(path, entries)?;
    // Check the declared architecture against the bytes present before allocating for it:
    // a damaged header claiming [1e12, 1e12] must be an error, not an allocation abort.
    let file_bytes = bytes.len();
    let fits = Mlp::parameter_count_of_head(&meta.layer_sizes, meta.head)
        .and_then(|count| count.checked_mul(size_of::<f32>()))
        .is_some_and(|needed| needed <= file_bytes);
    if !fits {
        return Err(NnError::InvalidMetadata {
            path: path.to_path_buf(),
            key: "layer_sizes".into(),
            reason: format!(
                "{:?} needs more f32 parameters than the whole file ({file_bytes} bytes) \
                 holds; the metadata and the tensors disagree",
                meta.layer_sizes
            ),
        });
    }
    let mut network =
        Mlp::zeros(&meta.layer_sizes, meta.head).map_err(|error| NnError::InvalidMetadata {
            path: path.to_path_buf(),
            key: "layer_sizes".into(),
            reason: error.to_string(),
        })?;
    // `read_metadata` checked that the tensors tile the data after the header exactly.
    let data = &bytes[8 + header_length..];
    let mut expected_names = Vec::with_capacity(2 * network.layer_count());
    for layer in 0..network.layer_count() {
        let (inputs, outputs) = network.layer_shape(layer);
        let (weight, bias) = (weight_name(layer), bias_name(layer));
        let file = (&header, data);
        read_tensor(
            path,
            file,
            &weight,
            &[outputs, inputs],
            network.weight_mut(layer),
        )?;
        read_tensor(path, file, &bias, &[outputs], network.bias_mut(layer))?;
        expected_names.extend([weight, bias]);
    }
    if let Some(extra) = header
        .offset_keys()
        .into_iter()
        .find(|name| !expected_names.contains(name))
    {
        return Err(NnError::UnexpectedTensor {
            path: path.to_path_buf(),
            tensor: extra,
            layer_sizes: meta.layer_sizes,
        });
    }
    match entries.get(CHECKSUM_KEY) {
        Some(stored) => {
            let computed = checksum(data);
            if *stored != computed {
                return Err(NnError::Corrupt {
                    path: path.to_path_buf(),
                    reason: format!(
                        "{CHECKSUM_KEY} is {stored:?} but the tensor data hashes to \
                         {computed:?}: the weights changed after saving (a damaged copy or \
                         an edit); copy or save it again"
                    ),
                });
            }
        }
        None => {
            if !WARNED_NO_CHECKSUM.swap(true, std::sync::atomic::Ordering::Relaxed) {
                eprintln!(
                    "warning: snapshot {} has no {CHECKSUM_KEY} (written before igoal \
                     recorded one), so its weights cannot be checked; saving it again adds \
                     one (said once per process)",
                    path.display()
                );
            }
        }
    }
    network
        .set_value_stream(meta.value_stream)
        .map_err(|reason| NnError::InvalidMetadata {
            path: path.to_path_buf(),
            key: "value_stream".into(),
            reason,
        })?;
    Ok((network, meta))
}

/// The error for a file safetensors refuses. A truncated file (header or data cut short)
/// is told from other damage because the fix differs: it is usually an interrupted copy
/// that can be fetched again.
fn read_error(path: &Path, bytes: &[u8], error: SafeTensorError) -> NnError {
    let truncated = |expected_bytes: usize| NnError::Truncated {
        path: path.to_path_buf(),
        expected_bytes: expected_bytes as u64,
        actual_bytes: bytes.len() as u64,
    };
    let header_end = bytes
        .first_chunk::<8>()
        .and_then(|length| usize::try_from(u64::from_le_bytes(*length)).ok())
        .and_then(|length| length.checked_add(8));
    match (error, header_end) {
        (SafeTensorError::HeaderTooSmall, _) => truncated(8),
        (SafeTensorError::InvalidHeaderLength, Some(header_end)) => truncated(header_end),
        // The header is valid but the data is shorter or longer than it says; only the
        // header's own data length tells which.
        (SafeTensorError::MetadataIncompleteBuffer, Some(header_end)) => {
            let data_end = bytes
                .get(8..header_end)
                .and_then(|header| serde_json::from_slice::<Metadata>(header).ok())
                .map(|header| header_end + header.data_len());
            match data_end {
                Some(data_end) if bytes.len() < data_end => truncated(data_end),
                _ => NnError::Corrupt {
                    path: path.to_path_buf(),
                    reason: "the tensor data does not end where the header says (trailing \
                             bytes)"
                        .into(),
                },
            }
        }
        (other, _) => NnError::Corrupt {
            path: path.to_path_buf(),
            reason: format!("not a valid safetensors file: {other}"),
        },
    }
}

/// Checks tensor `name`'s dtype and shape and reads it into `destination`, refusing
/// non-finite values.
fn read_tensor(
    path: &Path,
    (header, data): (&Metadata, &[u8]),
    name: &str,
    shape: &[usize],
    destination: &mut [f32],
) -> Result<(), NnError> {
    let (path, tensor) = (path.to_path_buf(), name.to_string());
    let Some(info) = header.info(name) else {
        return Err(NnError::MissingTensor { path, tensor });
    };
    if info.dtype != Dtype::F32 {
        let found = format!("{:?}", info.dtype);
        return Err(NnError::WrongDtype {
            path,
            tensor,
            found,
        });
    }
    if info.shape != shape {
        let (expected, found) = (shape.to_vec(), info.shape.clone());
        return Err(NnError::ShapeMismatch {
            path,
            tensor,
            expected,
            found,
        });
    }
    let (start, end) = info.data_offsets;
    let values = data[start..end].chunks_exact(size_of::<f32>());
    for (index, (slot, value)) in destination.iter_mut().zip(values).enumerate() {
        *slot = f32::from_le_bytes(value.try_into().expect("chunks of four bytes"));
        if !slot.is_finite() {
            let value = *slot;
            return Err(NnError::NonFiniteWeight {
                path,
                tensor,
                index,
                value,
            });
        }
    }
    Ok(())
}

/// Writes through the crate's one atomic writer ([`crate::atomic_file`]).
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), NnError> {
    crate::atomic_file::write_atomic(path, bytes).map_err(|source| NnError::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests;
