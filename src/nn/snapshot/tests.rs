//! Snapshot tests: round trips, metadata, every damaged or mismatched file's named error.

use super::super::InferenceWorkspace;
use super::*;
use safetensors::tensor::TensorView;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

static TEMPORARY_COUNTER: AtomicU64 = AtomicU64::new(0);

fn scratch_directory(name: &str) -> PathBuf {
    let directory = std::env::temp_dir().join(format!(
        "igoal-nn-{name}-{}-{}",
        std::process::id(),
        TEMPORARY_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&directory).unwrap();
    directory
}

fn sample() -> (Mlp, SnapshotMeta) {
    let network = Mlp::new(&[5, 8, 3], 17).unwrap();
    let mut meta = SnapshotMeta::for_network(&network, "DigitFlip-5-3", 4000, "abc123");
    meta.extras.insert("seed".into(), "7".into());
    meta.extras
        .insert("algorithm".into(), "igoal-latest".into());
    (network, meta)
}

/// Writes a sample snapshot, lets `damage` rewrite its bytes, and loads the result.
fn load_damaged(name: &str, damage: impl FnOnce(Vec<u8>) -> Vec<u8>) -> NnError {
    let directory = scratch_directory(name);
    let path = directory.join("snapshot.safetensors");
    let (network, meta) = sample();
    save(&path, &network, &meta).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, damage(bytes)).unwrap();
    let error = load(&path).unwrap_err();
    let message = error.to_string();
    assert!(
        message.contains("snapshot.safetensors"),
        "message names the file: {message}"
    );
    std::fs::remove_dir_all(&directory).unwrap();
    error
}

/// A tensor as `(name, shape, dtype, little-endian bytes)`.
type Tensor = (String, Vec<usize>, Dtype, Vec<u8>);

/// A file of `tensors` and `header` written by `safetensors::serialize` itself.
fn custom_file(tensors: Vec<Tensor>, header: Option<HashMap<String, String>>) -> Vec<u8> {
    let views = tensors.iter().map(|(name, shape, dtype, bytes)| {
        (name, TensorView::new(*dtype, shape.clone(), bytes).unwrap())
    });
    safetensors::serialize(views, header).unwrap()
}

/// `network`'s tensors as [`encode`] writes them, in layer order (weight, then bias).
fn tensors_of(network: &Mlp, meta: &SnapshotMeta) -> Vec<Tensor> {
    let bytes = encode(network, meta).unwrap();
    let (header_length, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let data = &bytes[8 + header_length..];
    let tensor = |name: String| {
        let info = header.info(&name).unwrap();
        let bytes = data[info.data_offsets.0..info.data_offsets.1].to_vec();
        (name, info.shape.clone(), info.dtype, bytes)
    };
    header.offset_keys().into_iter().map(tensor).collect()
}

fn sample_tensors() -> Vec<Tensor> {
    let (network, meta) = sample();
    tensors_of(&network, &meta)
}

#[test]
fn round_trip_gives_bit_identical_q_values() {
    let directory = scratch_directory("round-trip");
    let path = directory.join("agent.safetensors");
    let (network, meta) = sample();
    save(&path, &network, &meta).unwrap();
    let (loaded, loaded_meta) = load(&path).unwrap();
    assert_eq!(loaded_meta, meta);
    assert_eq!(loaded, network);
    let input: Vec<f32> = (0..40).map(|index| (index as f32 * 0.37).sin()).collect();
    let mut workspace = InferenceWorkspace::new(&network, 8);
    let expected = network
        .forward_inference(&input, 8, &mut workspace)
        .to_vec();
    let got = loaded.forward_inference(&input, 8, &mut workspace);
    let expected_bits: Vec<u32> = expected.iter().map(|value| value.to_bits()).collect();
    let got_bits: Vec<u32> = got.iter().map(|value| value.to_bits()).collect();
    assert_eq!(expected_bits, got_bits);
    let leftovers: Vec<_> = std::fs::read_dir(&directory).unwrap().collect();
    assert_eq!(leftovers.len(), 1, "no temporary file is left behind");
    std::fs::remove_dir_all(&directory).unwrap();
}

#[test]
fn saving_over_an_existing_snapshot_replaces_it() {
    let directory = scratch_directory("replace");
    let path = directory.join("agent.safetensors");
    let (network, meta) = sample();
    save(&path, &network, &meta).unwrap();
    let newer = Mlp::new(&[5, 8, 3], 99).unwrap();
    let newer_meta = SnapshotMeta {
        training_step: 8000,
        ..meta
    };
    save(&path, &newer, &newer_meta).unwrap();
    let (loaded, loaded_meta) = load(&path).unwrap();
    assert_eq!(loaded, newer);
    assert_eq!(loaded_meta.training_step, 8000);
    std::fs::remove_dir_all(&directory).unwrap();
}

/// Each `HashMap` gets its own random order, so two unsorted saves of the same network
/// almost surely differ; sorted, they never do.
#[test]
fn saving_the_same_network_twice_gives_identical_bytes() {
    let directory = scratch_directory("same-bytes");
    let (network, meta) = sample();
    let first = directory.join("first.safetensors");
    let second = directory.join("second.safetensors");
    save(&first, &network, &meta).unwrap();
    save(&second, &network, &meta).unwrap();
    let bytes = std::fs::read(&first).unwrap();
    assert_eq!(bytes, std::fs::read(&second).unwrap());
    for _ in 0..8 {
        assert_eq!(encode(&network, &meta).unwrap(), bytes);
    }
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + header_len]).unwrap();
    let keys: Vec<usize> = ["activation", "config_hash", "env_id", "extra.algorithm"]
        .iter()
        .map(|key| header.find(&format!("\"{key}\"")).unwrap())
        .collect();
    assert!(keys.is_sorted(), "metadata keys in order: {header}");
    assert_eq!(load(&first).unwrap(), (network, meta));
    std::fs::remove_dir_all(&directory).unwrap();
}

#[test]
fn header_is_readable_as_plain_safetensors() {
    let (network, meta) = sample();
    let bytes = encode(&network, &meta).unwrap();
    let tensors = SafeTensors::deserialize(&bytes).unwrap();
    let weight = tensors.tensor("layers.1.weight").unwrap();
    assert_eq!(weight.shape(), &[3, 8]);
    assert_eq!(&weight.data()[..4], &network.weight(1)[0].to_le_bytes());
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let header = header.metadata().as_ref().unwrap();
    assert_eq!(header["layer_sizes"], "[5,8,3]");
    assert_eq!(header["extra.seed"], "7");
}

/// Every single-byte corruption and every truncation of a valid file loads or fails
/// with an error; none panics.
#[test]
fn no_corruption_or_truncation_panics() {
    let (network, meta) = sample();
    let bytes = encode(&network, &meta).unwrap();
    let path = Path::new("fuzzed.safetensors");
    for position in 0..bytes.len() {
        for flip in [0x01u8, 0x80, 0xFF] {
            let mut damaged = bytes.clone();
            damaged[position] ^= flip;
            if let Ok((loaded, _)) = decode(path, &damaged) {
                assert!(loaded.first_non_finite().is_none());
            }
        }
    }
    for length in 0..bytes.len() {
        let error = decode(path, &bytes[..length]).unwrap_err();
        assert!(error.to_string().contains("fuzzed.safetensors"));
    }
}

#[test]
fn a_flipped_weight_byte_fails_the_checksum_and_files_without_one_load() {
    let (network, meta) = sample();
    let bytes = encode(&network, &meta).unwrap();
    let (header_length, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let stored = &header.metadata().as_ref().unwrap()[CHECKSUM_KEY];
    assert_eq!(*stored, checksum(&bytes[8 + header_length..]));
    // The lowest mantissa bit of the first weight: still finite, a different network.
    let mut damaged = bytes.clone();
    damaged[8 + header_length] ^= 0x01;
    let error = decode(Path::new("flipped.safetensors"), &damaged).unwrap_err();
    match &error {
        NnError::Corrupt { reason, .. } => {
            assert!(reason.contains(CHECKSUM_KEY), "{error}")
        }
        other => panic!("expected Corrupt, got {other}"),
    }
    // A file without the key (an older igoal's) loads as before.
    let old = custom_file(sample_tensors(), Some(meta.to_header()));
    let (loaded, loaded_meta) = decode(Path::new("old.safetensors"), &old).unwrap();
    assert_eq!((loaded, loaded_meta), (network, meta));
}

#[test]
fn missing_file_is_an_io_error() {
    let error = load("/nonexistent/igoal/agent.safetensors").unwrap_err();
    assert!(matches!(error, NnError::Io { .. }), "{error}");
}

#[test]
fn truncated_files_are_reported_as_truncated() {
    for keep in [0, 5, 20, 200] {
        let error = load_damaged("truncated", |bytes| {
            let keep = if keep == 200 { bytes.len() - 7 } else { keep };
            bytes[..keep].to_vec()
        });
        assert!(
            matches!(error, NnError::Truncated { .. }),
            "keep {keep}: {error}"
        );
    }
}

#[test]
fn garbage_is_reported_as_corrupt() {
    let error = load_damaged("garbage", |_| b"this is not a snapshot at all".to_vec());
    assert!(matches!(error, NnError::Corrupt { .. }), "{error}");
    let error = load_damaged("bad-json", |mut bytes| {
        bytes[9] = b'#';
        bytes
    });
    assert!(matches!(error, NnError::Corrupt { .. }), "{error}");
    let error = load_damaged("trailing", |mut bytes| {
        bytes.extend_from_slice(&[0; 8]);
        bytes
    });
    assert!(matches!(error, NnError::Corrupt { .. }), "{error}");
}

#[test]
fn missing_tensor_is_named() {
    let (_, meta) = sample();
    let mut tensors = sample_tensors();
    tensors.remove(3);
    let error = load_damaged("missing", |_| custom_file(tensors, Some(meta.to_header())));
    match error {
        NnError::MissingTensor { tensor, .. } => assert_eq!(tensor, "layers.1.bias"),
        other => panic!("expected MissingTensor, got {other}"),
    }
}

#[test]
fn extra_tensor_is_rejected() {
    let (_, meta) = sample();
    let mut tensors = sample_tensors();
    tensors.push((
        "layers.2.weight".into(),
        vec![1, 3],
        Dtype::F32,
        vec![0; 12],
    ));
    let error = load_damaged("extra", |_| custom_file(tensors, Some(meta.to_header())));
    assert!(matches!(error, NnError::UnexpectedTensor { .. }), "{error}");
}

#[test]
fn wrong_shape_and_dtype_are_rejected() {
    let (_, meta) = sample();
    let mut tensors = sample_tensors();
    tensors[0].1 = vec![5, 8];
    let error = load_damaged("shape", |_| custom_file(tensors, Some(meta.to_header())));
    match error {
        NnError::ShapeMismatch {
            tensor,
            expected,
            found,
            ..
        } => {
            assert_eq!(tensor, "layers.0.weight");
            assert_eq!(expected, vec![8, 5]);
            assert_eq!(found, vec![5, 8]);
        }
        other => panic!("expected ShapeMismatch, got {other}"),
    }
    let mut tensors = sample_tensors();
    tensors[1] = ("layers.0.bias".into(), vec![8], Dtype::F64, vec![0; 64]);
    let error = load_damaged("dtype", |_| custom_file(tensors, Some(meta.to_header())));
    assert!(matches!(error, NnError::WrongDtype { .. }), "{error}");
}

#[test]
fn nan_weights_are_rejected_on_load_and_on_save() {
    let (_, meta) = sample();
    let mut tensors = sample_tensors();
    tensors[2].3[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
    let error = load_damaged("nan", |_| custom_file(tensors, Some(meta.to_header())));
    match error {
        NnError::NonFiniteWeight { tensor, index, .. } => {
            assert_eq!(tensor, "layers.1.weight");
            assert_eq!(index, 2);
        }
        other => panic!("expected NonFiniteWeight, got {other}"),
    }
    let directory = scratch_directory("save-nan");
    let (mut network, meta) = sample();
    network.bias_mut(0)[3] = f32::INFINITY;
    let error = save(directory.join("bad.safetensors"), &network, &meta).unwrap_err();
    match error {
        NnError::NonFiniteWeight { tensor, index, .. } => {
            assert_eq!(tensor, "layers.0.bias");
            assert_eq!(index, 3);
        }
        other => panic!("expected NonFiniteWeight, got {other}"),
    }
    assert_eq!(
        std::fs::read_dir(&directory).unwrap().count(),
        0,
        "nothing written"
    );
    std::fs::remove_dir_all(&directory).unwrap();
}

#[test]
fn unparsable_metadata_is_rejected_with_its_key() {
    let (_, meta) = sample();
    let cases: [(&str, Option<&str>); 4] = [
        ("layer_sizes", Some("[5, eight, 3]")),
        ("training_step", Some("-4")),
        ("env_id", None),
        ("format", Some("something-else")),
    ];
    for (key, value) in cases {
        let mut header = meta.to_header();
        match value {
            Some(value) => header.insert(key.into(), value.into()),
            None => header.remove(key),
        };
        let error = load_damaged("metadata", |_| custom_file(sample_tensors(), Some(header)));
        match error {
            NnError::InvalidMetadata { key: found, .. } => assert_eq!(found, key),
            other => panic!("{key}: expected InvalidMetadata, got {other}"),
        }
    }
    let error = load_damaged("no-metadata", |_| custom_file(sample_tensors(), None));
    assert!(matches!(error, NnError::InvalidMetadata { .. }), "{error}");
    let mut header = meta.to_header();
    header.insert(
        "layer_sizes".into(),
        "[1000000000000, 1000000000000]".into(),
    );
    let error = load_damaged("huge", |_| custom_file(sample_tensors(), Some(header)));
    assert!(matches!(error, NnError::InvalidMetadata { .. }), "{error}");
    let mut header = meta.to_header();
    header.insert("layer_sizes".into(), "[5, 9, 3]".into());
    let error = load_damaged("meta-shape", |_| {
        custom_file(sample_tensors(), Some(header))
    });
    assert!(matches!(error, NnError::ShapeMismatch { .. }), "{error}");
}

#[test]
fn load_expect_checks_architecture_and_env() {
    let directory = scratch_directory("expect");
    let path = directory.join("adversary.safetensors");
    let (network, meta) = sample();
    save(&path, &network, &meta).unwrap();
    let expectation = SnapshotExpectation {
        layer_sizes: Some(&[5, 8, 3]),
        env_id: Some("DigitFlip-5-3"),
    };
    assert!(load_expect(&path, expectation).is_ok());
    let error = load_expect(
        &path,
        SnapshotExpectation {
            layer_sizes: Some(&[5, 64, 3]),
            ..expectation
        },
    )
    .unwrap_err();
    assert!(
        matches!(error, NnError::SnapshotArchitectureMismatch { .. }),
        "{error}"
    );
    let error = load_expect(
        &path,
        SnapshotExpectation {
            env_id: Some("DigitFlip-9-4"),
            ..expectation
        },
    )
    .unwrap_err();
    assert!(matches!(error, NnError::EnvMismatch { .. }), "{error}");
    std::fs::remove_dir_all(&directory).unwrap();
}

fn dueling_sample() -> (Mlp, SnapshotMeta) {
    let network = Mlp::with_head(&[5, 8, 3], 17, Head::Dueling).unwrap();
    let meta = SnapshotMeta::for_network(&network, "DigitFlip-5-3", 4000, "abc123");
    (network, meta)
}

#[test]
fn dueling_round_trip_gives_bit_identical_q_values() {
    let directory = scratch_directory("dueling-round-trip");
    let path = directory.join("dueling.safetensors");
    let (network, meta) = dueling_sample();
    assert_eq!(meta.head, Head::Dueling);
    save(&path, &network, &meta).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let header = header.metadata().as_ref().unwrap();
    assert_eq!(header["head"], "dueling");
    assert_eq!(header["layer_sizes"], "[5,8,3]");
    let tensors = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(tensors.tensor("layers.1.weight").unwrap().shape(), &[4, 8]);
    assert_eq!(tensors.tensor("layers.1.bias").unwrap().shape(), &[4]);
    let (loaded, loaded_meta) = load(&path).unwrap();
    assert_eq!(loaded_meta, meta);
    assert_eq!(loaded, network);
    assert_eq!(loaded.head(), Head::Dueling);
    let input: Vec<f32> = (0..40).map(|index| (index as f32 * 0.37).sin()).collect();
    let bits = |values: &[f32]| -> Vec<u32> { values.iter().map(|v| v.to_bits()).collect() };
    assert_eq!(
        bits(&loaded.predict(&input, 8)),
        bits(&network.predict(&input, 8))
    );
    let expectation = SnapshotExpectation {
        layer_sizes: Some(&[5, 8, 3]),
        env_id: Some("DigitFlip-5-3"),
    };
    assert_eq!(load_expect(&path, expectation).unwrap().0, network);
    std::fs::remove_dir_all(&directory).unwrap();
}

#[test]
fn plain_snapshots_record_their_head_and_files_without_it_load_as_plain() {
    let (network, meta) = sample();
    assert_eq!(meta.head, Head::Plain);
    assert_eq!(meta.to_header()["head"], "plain");
    let mut header = meta.to_header();
    header.remove("head");
    let directory = scratch_directory("no-head");
    let path = directory.join("old.safetensors");
    std::fs::write(&path, custom_file(sample_tensors(), Some(header))).unwrap();
    let (loaded, loaded_meta) = load(&path).unwrap();
    assert_eq!(loaded_meta, meta);
    assert_eq!(loaded, network);
    std::fs::remove_dir_all(&directory).unwrap();
}

#[test]
fn unknown_or_mismatched_head_is_a_named_error() {
    let (_, meta) = sample();
    let mut header = meta.to_header();
    header.insert("head".into(), "triple".into());
    let error = load_damaged("bad-head", |_| custom_file(sample_tensors(), Some(header)));
    match &error {
        NnError::InvalidMetadata { key, reason, .. } => {
            assert_eq!(key, "head");
            assert!(reason.contains("triple"), "{error}");
        }
        other => panic!("expected InvalidMetadata, got {other}"),
    }
    // A plain file declared dueling: its last layer is one output short.
    let mut header = meta.to_header();
    header.insert("head".into(), "dueling".into());
    let error = load_damaged("plain-as-dueling", |_| {
        custom_file(sample_tensors(), Some(header))
    });
    match error {
        NnError::ShapeMismatch {
            tensor, expected, ..
        } => {
            assert_eq!(tensor, "layers.1.weight");
            assert_eq!(expected, vec![4, 8]);
        }
        other => panic!("expected ShapeMismatch, got {other}"),
    }
    // A dueling file read without its head (as a reader predating the key would).
    let (network, meta) = dueling_sample();
    let mut header = meta.to_header();
    header.remove("head");
    let stripped = custom_file(tensors_of(&network, &meta), Some(header));
    let error = decode(Path::new("stripped.safetensors"), &stripped).unwrap_err();
    assert!(matches!(error, NnError::ShapeMismatch { .. }), "{error}");
    // Saving with meta of the other head.
    let directory = scratch_directory("head-mismatch");
    let (network, mut meta) = dueling_sample();
    meta.head = Head::Plain;
    let error = save(directory.join("agent.safetensors"), &network, &meta).unwrap_err();
    assert!(
        matches!(&error, NnError::InvalidMetadata { key, .. } if key == "head"),
        "{error}"
    );
    std::fs::remove_dir_all(&directory).unwrap();
}

#[test]
fn save_rejects_meta_of_another_architecture() {
    let directory = scratch_directory("meta-mismatch");
    let (network, mut meta) = sample();
    meta.layer_sizes = vec![5, 3];
    let error = save(directory.join("agent.safetensors"), &network, &meta).unwrap_err();
    assert!(matches!(error, NnError::InvalidMetadata { .. }), "{error}");
    std::fs::remove_dir_all(&directory).unwrap();
}

/// A separate value stream round-trips (same Q-values, a network that still trains as
/// two streams) and says so in the header; a shared network's file says nothing, so
/// its bytes are those of before the key existed.
#[test]
fn separate_value_stream_round_trip_and_mismatches() {
    let directory = scratch_directory("separate");
    let path = directory.join("separate.safetensors");
    let network = Mlp::dueling_separate(&[5, 6, 4, 3], 12).unwrap();
    let meta = SnapshotMeta::for_network(&network, "DigitFlip-5-3", 4000, "abc123");
    assert_eq!(meta.value_stream, ValueStream::Separate);
    save(&path, &network, &meta).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let header = header.metadata().as_ref().unwrap();
    assert_eq!(header["value_stream"], "separate");
    assert_eq!(header["layer_sizes"], "[5,12,8,3]");
    let (loaded, loaded_meta) = load(&path).unwrap();
    assert_eq!(loaded_meta, meta);
    assert_eq!(loaded, network);
    assert_eq!(loaded.value_stream(), ValueStream::Separate);
    let input: Vec<f32> = (0..40).map(|index| (index as f32 * 0.37).sin()).collect();
    let bits = |values: &[f32]| -> Vec<u32> { values.iter().map(|v| v.to_bits()).collect() };
    assert_eq!(
        bits(&loaded.predict(&input, 8)),
        bits(&network.predict(&input, 8))
    );

    let (shared, shared_meta) = dueling_sample();
    let shared_path = directory.join("shared.safetensors");
    save(&shared_path, &shared, &shared_meta).unwrap();
    let bytes = std::fs::read(&shared_path).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    assert!(
        !header
            .metadata()
            .as_ref()
            .unwrap()
            .contains_key("value_stream")
    );
    assert_eq!(
        load(&shared_path).unwrap().0.value_stream(),
        ValueStream::Shared
    );

    // The meta must describe the network.
    let error = save(
        &path,
        &shared,
        &SnapshotMeta {
            value_stream: ValueStream::Separate,
            ..shared_meta
        },
    )
    .unwrap_err()
    .to_string();
    assert!(error.contains("value_stream"), "{error}");

    // A full dueling network of the doubled widths claiming a separate value stream.
    let full = Mlp::with_head(&[5, 12, 8, 3], 3, Head::Dueling).unwrap();
    let full_meta = SnapshotMeta::for_network(&full, "DigitFlip-5-3", 4000, "abc123");
    let mut claimed = full_meta.clone();
    claimed.value_stream = ValueStream::Separate;
    let forged = directory.join("forged.safetensors");
    std::fs::write(
        &forged,
        custom_file(tensors_of(&full, &full_meta), Some(claimed.to_header())),
    )
    .unwrap();
    let error = load(&forged).unwrap_err().to_string();
    assert!(
        error.contains("value_stream") && error.contains("off the blocks"),
        "{error}"
    );
    let mut header = full_meta.to_header();
    header.insert("value_stream".into(), "twin".into());
    std::fs::write(
        &forged,
        custom_file(tensors_of(&full, &full_meta), Some(header)),
    )
    .unwrap();
    let error = load(&forged).unwrap_err().to_string();
    assert!(error.contains("shared, separate"), "{error}");
    std::fs::remove_dir_all(&directory).unwrap();
}
