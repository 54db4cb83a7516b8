//! The MLP's unit tests: forward and backward against the scalar reference, heads, the
//! separate value stream, initialisations, workspaces, clipping.

use super::super::reference::reference_forward;
use super::*;
use crate::rng::Stream;

fn sample_input(rows: usize, columns: usize, seed: u64) -> Vec<f32> {
    let mut generator = Stream::splitmix64(seed);
    (0..rows * columns)
        .map(|_| generator.next_symmetric_f32(1.0))
        .collect()
}

#[test]
fn rejects_invalid_architectures() {
    assert!(matches!(
        Mlp::new(&[4], 0),
        Err(NnError::InvalidArchitecture { .. })
    ));
    assert!(matches!(
        Mlp::new(&[4, 0, 2], 0),
        Err(NnError::InvalidArchitecture { .. })
    ));
}

#[test]
fn parameter_layout_matches_pytorch_linear() {
    let network = Mlp::new(&[3, 5, 2], 1).unwrap();
    assert_eq!(network.parameters().len(), 3 * 5 + 5 + 5 * 2 + 2);
    assert_eq!(
        Mlp::parameter_count_of(&[3, 5, 2]),
        Some(network.parameters().len())
    );
    assert_eq!(Mlp::parameter_count_of(&[usize::MAX, 2]), None);
    assert_eq!(network.weight(0).len(), 15);
    assert_eq!(network.bias(1).len(), 2);
    assert_eq!(network.layer_count(), 2);
}

#[test]
fn same_seed_gives_same_weights_and_other_seed_differs() {
    let first = Mlp::new(&[45, 64, 64, 2], 42).unwrap();
    let again = Mlp::new(&[45, 64, 64, 2], 42).unwrap();
    let other = Mlp::new(&[45, 64, 64, 2], 43).unwrap();
    assert_eq!(first.parameters(), again.parameters());
    let differing = first
        .parameters()
        .iter()
        .zip(other.parameters())
        .filter(|(left, right)| left != right)
        .count();
    assert!(differing > first.parameters().len() * 9 / 10);
}

#[test]
fn initialization_respects_its_bounds() {
    let network = Mlp::new(&[16, 8, 4], 3).unwrap();
    let bound = 1.0 / 4.0;
    assert!(network.weight(0).iter().all(|weight| weight.abs() <= bound));
    let he = Mlp::with_initialization(&[16, 8, 4], 3, Initialization::HeUniform).unwrap();
    assert!(he.bias(0).iter().all(|&bias| bias == 0.0));
    let he_bound = (6.0f32 / 16.0).sqrt();
    assert!(he.weight(0).iter().all(|weight| weight.abs() <= he_bound));
    assert!(he.weight(0).iter().any(|weight| weight.abs() > bound));
    let glorot = Mlp::with_initialization(&[16, 8, 4], 3, Initialization::Glorot).unwrap();
    assert!(
        glorot
            .bias(0)
            .iter()
            .chain(glorot.bias(1))
            .all(|&bias| bias == 0.0)
    );
    for (layer, fans) in [(0, 16.0f32 + 8.0), (1, 8.0 + 4.0)] {
        let bound = (6.0 / fans).sqrt();
        let weights = glorot.weight(layer);
        assert!(weights.iter().all(|weight| weight.abs() <= bound));
        assert!(weights.iter().any(|weight| weight.abs() > 0.8 * bound));
    }
}

#[test]
fn glorot_on_a_separate_stream_bounds_each_block_by_its_own_fans() {
    // [5, 6, 8, 24], stored [5, 12, 16, 24]: hidden units are the advantage block then
    // the value block; the stored last layer has 25 rows, V first.
    let sizes = [5, 6, 8, 24];
    let default = Mlp::dueling_separate(&sizes, 9).unwrap();
    let same = Mlp::dueling_separate_with(&sizes, 9, Initialization::PyTorchDefault).unwrap();
    assert_eq!(default.parameters(), same.parameters());
    let glorot = Mlp::dueling_separate_with(&sizes, 9, Initialization::Glorot).unwrap();
    assert_eq!(glorot.value_stream(), ValueStream::Separate);
    let within = |weights: &[f32], bound: f32| {
        weights.iter().all(|weight| weight.abs() <= bound)
            && weights.iter().any(|weight| weight.abs() > 0.6 * bound)
    };
    assert!(within(glorot.weight(0), (6.0f32 / (5.0 + 6.0)).sqrt()));
    let middle = glorot.weight(1); // [16, 12]
    for (row, weights) in middle.chunks_exact(12).enumerate() {
        let (on, off) = if row < 8 {
            (&weights[..6], &weights[6..])
        } else {
            (&weights[6..], &weights[..6])
        };
        assert!(within(on, (6.0f32 / (6.0 + 8.0)).sqrt()), "row {row}");
        assert!(off.iter().all(|&weight| weight == 0.0), "row {row}");
    }
    let last = glorot.weight(2); // [25, 16]
    let value_bound = (6.0f32 / (8.0 + 1.0)).sqrt();
    let advantage_bound = (6.0f32 / (8.0 + 24.0)).sqrt();
    assert!(within(&last[8..16], value_bound));
    assert!(
        last[8..16]
            .iter()
            .any(|weight| weight.abs() > advantage_bound)
    );
    for weights in last[16..].chunks_exact(16) {
        assert!(within(&weights[..8], advantage_bound));
    }
    assert!((0..3).all(|layer| glorot.bias(layer).iter().all(|&bias| bias == 0.0)));
}

#[test]
fn forward_matches_the_f64_reference_at_several_batches() {
    let network = Mlp::new(&[7, 16, 9, 3], 11).unwrap();
    let parameters: Vec<f64> = network
        .parameters()
        .iter()
        .map(|&value| value.into())
        .collect();
    let mut workspace = Workspace::new(&network, 2);
    let mut inference = InferenceWorkspace::new(&network, 2);
    for batch in [1, 2, 5, 64, 130] {
        let input = sample_input(batch, 7, batch as u64);
        let input64: Vec<f64> = input.iter().map(|&value| value.into()).collect();
        let expected = reference_forward(&network, &parameters, &input64);
        let training = network.forward_into(&input, batch, &mut workspace).to_vec();
        let inferred = network.forward_inference(&input, batch, &mut inference);
        assert_eq!(training, inferred, "both forward paths agree bit for bit");
        for (got, want) in training.iter().zip(&expected) {
            assert!((f64::from(*got) - want).abs() < 1e-5, "{got} vs {want}");
        }
    }
    assert_eq!(workspace.capacity(), 130);
}

/// Narrow layers go through the column-major scratch, wide ones straight to the
/// output: both must agree with the oracle.
#[test]
fn narrow_and_wide_layers_match_the_reference() {
    for sizes in [
        vec![3, 4, 2],
        vec![70, 5, 33, 1],
        vec![17, 9, 8, 12],
        vec![16, 40, 40],
    ] {
        let network = Mlp::new(&sizes, 5).unwrap();
        let parameters: Vec<f64> = network
            .parameters()
            .iter()
            .map(|&value| value.into())
            .collect();
        let input = sample_input(13, sizes[0], 2);
        let input64: Vec<f64> = input.iter().map(|&value| value.into()).collect();
        let expected = reference_forward(&network, &parameters, &input64);
        for (got, want) in network.predict(&input, 13).iter().zip(&expected) {
            assert!(
                (f64::from(*got) - want).abs() < 1e-5,
                "{sizes:?}: {got} vs {want}"
            );
        }
    }
}

#[test]
fn one_inference_workspace_serves_networks_of_any_shape() {
    let wide = Mlp::new(&[64, 64, 64], 1).unwrap();
    let narrow = Mlp::new(&[2, 3, 2], 2).unwrap();
    let mut workspace = InferenceWorkspace::new(&wide, 64);
    let input = sample_input(1000, 2, 9);
    let shared = narrow
        .forward_inference(&input, 1000, &mut workspace)
        .to_vec();
    assert_eq!(shared, narrow.predict(&input, 1000));
    let wide_input = sample_input(3, 64, 1);
    let again = wide
        .forward_inference(&wide_input, 3, &mut workspace)
        .to_vec();
    assert_eq!(again, wide.predict(&wide_input, 3));
}

#[test]
fn single_layer_network_is_linear() {
    let mut network = Mlp::new(&[2, 1], 0).unwrap();
    network.weight_mut(0).copy_from_slice(&[2.0, -3.0]);
    network.bias_mut(0).copy_from_slice(&[0.5]);
    assert_eq!(network.predict(&[1.0, 1.0, -1.0, 0.0], 2), vec![-0.5, -1.5]);
}

#[test]
fn copy_and_polyak_follow_their_formulas() {
    let online = Mlp::new(&[4, 8, 2], 1).unwrap();
    let mut target = Mlp::new(&[4, 8, 2], 2).unwrap();
    let before = target.clone();
    target.polyak(&online, 0.25).unwrap();
    for ((&mixed, &old), &new) in target
        .parameters()
        .iter()
        .zip(before.parameters())
        .zip(online.parameters())
    {
        assert!((mixed - (0.75 * old + 0.25 * new)).abs() < 1e-7);
    }
    target.polyak(&online, 0.0).unwrap();
    let unchanged = target.clone();
    target.polyak(&online, 0.0).unwrap();
    assert_eq!(target, unchanged);
    target.polyak(&online, 1.0).unwrap();
    assert_eq!(target.parameters(), online.parameters());
    let mut copy = Mlp::new(&[4, 8, 2], 9).unwrap();
    copy.copy_from(&online).unwrap();
    assert_eq!(copy, online);
    let mut wrong = Mlp::new(&[4, 7, 2], 9).unwrap();
    assert!(matches!(
        wrong.copy_from(&online),
        Err(NnError::ArchitectureMismatch { .. })
    ));
    assert!(matches!(
        wrong.polyak(&online, 0.5),
        Err(NnError::ArchitectureMismatch { .. })
    ));
    assert!(matches!(
        target.polyak(&online, 1.5),
        Err(NnError::InvalidArgument { .. })
    ));
}

/// The cheap bound never changes a result: below, at and above the bound, and for
/// gradients too long for the bound, both clips give the same bits.
#[test]
fn clip_to_global_norm_matches_clip_global_norm_bit_for_bit() {
    let network = Mlp::new(&[45, 64, 64, 2], 3).unwrap();
    let mut generator = Stream::splitmix64(8);
    let mut base = Gradients::new(&network);
    for value in base.as_mut_slice() {
        *value = generator.next_symmetric_f32(1.0);
    }
    let norm = base.global_norm();
    for max_norm in [norm * 0.5, norm * 0.9995, norm, norm * 1.0005, norm * 2.0] {
        let mut exact = base.clone();
        exact.clip_global_norm(max_norm);
        let mut cheap = base.clone();
        let clipped = cheap.clip_to_global_norm(max_norm);
        assert_eq!(clipped, exact != base, "max_norm {max_norm}");
        let bits = |gradients: &Gradients| -> Vec<u32> {
            gradients
                .as_slice()
                .iter()
                .map(|value| value.to_bits())
                .collect()
        };
        assert_eq!(bits(&cheap), bits(&exact), "max_norm {max_norm}");
    }
    let mut infinite = base.clone();
    infinite.as_mut_slice()[5] = f32::MAX;
    let mut exact = infinite.clone();
    exact.clip_global_norm(10.0);
    assert!(infinite.clip_to_global_norm(10.0));
    assert_eq!(infinite, exact);
}

#[test]
fn clipping_scales_to_the_bound_and_returns_the_old_norm() {
    let network = Mlp::new(&[1, 1], 0).unwrap();
    let mut gradients = Gradients::new(&network);
    gradients.as_mut_slice().copy_from_slice(&[3.0, 4.0]);
    assert_eq!(gradients.global_norm(), 5.0);
    let norm = gradients.clip_global_norm(1.0);
    assert_eq!(norm, 5.0);
    assert!((gradients.global_norm() - 1.0).abs() < 1e-5);
    let direction = gradients.as_slice()[0] / gradients.as_slice()[1];
    assert!(
        (direction - 0.75).abs() < 1e-6,
        "clipping keeps the direction"
    );
    let norm = gradients.clip_global_norm(10.0);
    assert!((norm - 1.0).abs() < 1e-5);
    assert!(!gradients.clip_to_global_norm(10.0));
    assert!(
        (gradients.global_norm() - 1.0).abs() < 1e-5,
        "under the bound: untouched"
    );
}

/// Networks are shared across rayon workers (acting, ranking); each worker owns its
/// workspace.
#[test]
fn types_can_cross_threads() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Mlp>();
    assert_send_sync::<Workspace>();
    assert_send_sync::<InferenceWorkspace>();
    assert_send_sync::<Gradients>();
}

#[test]
fn argmax_prefers_the_lowest_index_on_ties() {
    let mut actions = [9u32; 3];
    argmax_rows(&[1.0, 2.0, 2.0, 0.0, 5.0, 5.0], 2, &mut actions);
    assert_eq!(actions, [1, 0, 0]);
}

/// Sizes whose dueling last layer (`n + 1` outputs) goes through the narrow kernel
/// (3 + 1, and 7 + 1 at the bound) or straight through faer (8 + 1).
const DUELING_SIZES: [&[usize]; 3] = [&[7, 16, 9, 3], &[6, 12, 7], &[5, 10, 8]];

/// The plain `[.., n + 1]` network holding a dueling network's parameters.
fn as_plain(network: &Mlp) -> Mlp {
    let mut sizes = network.layer_sizes().to_vec();
    *sizes.last_mut().unwrap() += 1;
    let mut plain = Mlp::new(&sizes, 0).unwrap();
    plain.parameters_mut().copy_from_slice(network.parameters());
    plain
}

#[test]
fn dueling_layout_and_sizes_follow_the_convention() {
    let network = Mlp::with_head(&[3, 5, 2], 1, Head::Dueling).unwrap();
    assert_eq!(network.head(), Head::Dueling);
    assert_eq!(network.layer_sizes(), &[3, 5, 2]);
    assert_eq!(network.output_size(), 2);
    assert_eq!(network.max_width(), 5);
    assert_eq!(network.parameters().len(), 3 * 5 + 5 + 5 * 3 + 3);
    assert_eq!(
        Mlp::parameter_count_of_head(&[3, 5, 2], Head::Dueling),
        Some(network.parameters().len())
    );
    assert_eq!(
        Mlp::parameter_count_of_head(&[3, 5, 2], Head::Plain),
        Mlp::parameter_count_of(&[3, 5, 2])
    );
    assert_eq!(
        Mlp::parameter_count_of_head(&[2, usize::MAX], Head::Dueling),
        None
    );
    assert_eq!(Mlp::parameter_count_of_head(&[2], Head::Dueling), None);
    assert_eq!((network.weight(1).len(), network.bias(1).len()), (15, 3));
    assert_eq!(
        Mlp::with_head(&[4, 1], 0, Head::Dueling)
            .unwrap()
            .max_width(),
        4
    );
    assert_eq!(
        Mlp::with_head(&[2, 3], 0, Head::Dueling)
            .unwrap()
            .max_width(),
        4
    );
    assert!(matches!(
        Mlp::with_head(&[4, 0], 0, Head::Dueling),
        Err(NnError::InvalidArchitecture { .. })
    ));
    assert!(matches!(
        Mlp::with_head(&[1, usize::MAX], 0, Head::Dueling),
        Err(NnError::InvalidArchitecture { .. })
    ));
    assert_eq!(Head::default(), Head::Plain);
    assert_eq!(Mlp::new(&[3, 5, 2], 1).unwrap().head(), Head::Plain);
}

/// `with_head` draws what `new` draws: Plain is `new` itself, Dueling is `new` of the
/// stored sizes.
#[test]
fn with_head_initializes_like_new() {
    let plain = Mlp::with_head(&[45, 64, 64, 2], 42, Head::Plain).unwrap();
    assert_eq!(plain, Mlp::new(&[45, 64, 64, 2], 42).unwrap());
    let dueling = Mlp::with_head(&[45, 64, 64, 2], 42, Head::Dueling).unwrap();
    let stored = Mlp::new(&[45, 64, 64, 3], 42).unwrap();
    assert_eq!(dueling.parameters(), stored.parameters());
    assert_ne!(dueling, stored, "same parameters, other architecture");
}

/// The dueling forward is the plain forward of the stored `[.., n + 1]` network,
/// combined by hand in `f64`.
#[test]
fn dueling_forward_is_the_plain_forward_combined() {
    for sizes in DUELING_SIZES {
        let network = Mlp::with_head(sizes, 11, Head::Dueling).unwrap();
        let plain = as_plain(&network);
        let actions = network.output_size();
        let mut workspace = Workspace::new(&network, 2);
        let mut inference = InferenceWorkspace::new(&network, 2);
        for batch in [1, 2, 5, 64, 130] {
            let input = sample_input(batch, sizes[0], batch as u64);
            let stored = plain.predict(&input, batch);
            let expected: Vec<f64> = stored
                .chunks_exact(actions + 1)
                .flat_map(|row| {
                    let value = f64::from(row[0]);
                    let mean = row[1..].iter().map(|&a| f64::from(a)).sum::<f64>() / actions as f64;
                    row[1..].iter().map(move |&a| value + f64::from(a) - mean)
                })
                .collect();
            let training = network.forward_into(&input, batch, &mut workspace).to_vec();
            assert_eq!(training.len(), batch * actions);
            assert_eq!(workspace.output(), training);
            let inferred = network.forward_inference(&input, batch, &mut inference);
            assert_eq!(training, inferred, "both forward paths agree bit for bit");
            assert_eq!(network.predict(&input, batch), training);
            for (got, want) in training.iter().zip(&expected) {
                assert!(
                    (f64::from(*got) - want).abs() < 1e-6,
                    "{sizes:?}: {got} vs {want}"
                );
            }
        }
        assert_eq!(workspace.capacity(), 130);
    }
}

/// The mean subtraction makes V identifiable: the mean over actions of Q is V.
#[test]
fn dueling_mean_over_actions_is_the_state_value() {
    for sizes in DUELING_SIZES {
        let network = Mlp::with_head(sizes, 3, Head::Dueling).unwrap();
        let actions = network.output_size();
        let input = sample_input(50, sizes[0], 7);
        let stored = as_plain(&network).predict(&input, 50);
        let q = network.predict(&input, 50);
        for (q_row, stored_row) in q
            .chunks_exact(actions)
            .zip(stored.chunks_exact(actions + 1))
        {
            let mean = q_row.iter().sum::<f32>() / actions as f32;
            let value = stored_row[0];
            assert!(
                (mean - value).abs() <= 1e-6 * (1.0 + value.abs()),
                "{sizes:?}: mean Q {mean} vs V {value}"
            );
        }
    }
}

/// After warm-up the dueling forward writes into the same buffers every time.
#[test]
fn dueling_forward_reuses_its_buffers() {
    let network = Mlp::with_head(&[7, 16, 9, 3], 1, Head::Dueling).unwrap();
    let input = sample_input(64, 7, 1);
    let mut workspace = Workspace::new(&network, 64);
    let mut inference = InferenceWorkspace::new(&network, 64);
    let training = network.forward_into(&input, 64, &mut workspace).as_ptr();
    let inferred = network
        .forward_inference(&input, 64, &mut inference)
        .as_ptr();
    for batch in [64, 3, 64] {
        let input = &input[..batch * 7];
        assert_eq!(
            network.forward_into(input, batch, &mut workspace).as_ptr(),
            training
        );
        assert_eq!(
            network
                .forward_inference(input, batch, &mut inference)
                .as_ptr(),
            inferred
        );
    }
    assert_eq!(workspace.capacity(), 64);
}

#[test]
#[should_panic(expected = "workspace was built for another architecture")]
fn a_plain_workspace_refuses_a_dueling_network() {
    let network = Mlp::with_head(&[3, 4, 2], 0, Head::Dueling).unwrap();
    let plain = Mlp::new(&[3, 4, 2], 0).unwrap();
    let mut workspace = Workspace::new(&plain, 1);
    network.forward_into(&[0.0; 3], 1, &mut workspace);
}

#[test]
fn copy_polyak_and_equality_respect_the_head() {
    let online = Mlp::with_head(&[4, 8, 2], 1, Head::Dueling).unwrap();
    let mut target = Mlp::with_head(&[4, 8, 2], 2, Head::Dueling).unwrap();
    let clone = online.clone();
    assert_eq!(clone, online);
    target.polyak(&online, 1.0).unwrap();
    assert_eq!(target, online);
    let mut copy = Mlp::with_head(&[4, 8, 2], 9, Head::Dueling).unwrap();
    copy.copy_from(&online).unwrap();
    assert_eq!(copy, online);
    let mut plain = Mlp::new(&[4, 8, 2], 1).unwrap();
    assert_ne!(plain, online);
    let error = plain.copy_from(&online).unwrap_err();
    assert!(
        matches!(
            error,
            NnError::ArchitectureMismatch {
                expected_head: Head::Plain,
                found_head: Head::Dueling,
                ..
            }
        ),
        "{error}"
    );
    assert!(error.to_string().contains("dueling head"), "{error}");
    assert!(matches!(
        copy.polyak(&plain, 0.5),
        Err(NnError::ArchitectureMismatch { .. })
    ));
}

#[test]
fn dueling_backward_of_a_row_prefix_equals_backward_of_that_batch_alone() {
    let network = Mlp::with_head(&[5, 8, 3], 4, Head::Dueling).unwrap();
    let input = sample_input(6, 5, 1);
    let output_gradient = sample_input(3, 3, 2);
    let mut workspace = Workspace::new(&network, 6);
    let mut stacked = Gradients::new(&network);
    network.forward_into(&input, 6, &mut workspace);
    network.backward(&input, &mut workspace, &output_gradient, &mut stacked);
    let mut alone = Gradients::new(&network);
    network.forward_into(&input[..15], 3, &mut workspace);
    network.backward(&input[..15], &mut workspace, &output_gradient, &mut alone);
    assert_eq!(stacked, alone);
    assert!(stacked.as_slice().iter().all(|value| value.is_finite()));
}

/// A gradient that is the same for every action moves only V: the advantages' share
/// cancels in the mean.
#[test]
fn a_uniform_q_gradient_reaches_only_the_state_value() {
    let network = Mlp::with_head(&[3, 4, 2], 5, Head::Dueling).unwrap();
    let input = sample_input(2, 3, 3);
    let mut workspace = Workspace::new(&network, 2);
    let mut gradients = Gradients::new(&network);
    network.forward_into(&input, 2, &mut workspace);
    network.backward(
        &input,
        &mut workspace,
        &[0.5, 0.5, -1.0, -1.0],
        &mut gradients,
    );
    let bias_start = gradients.as_slice().len() - 3;
    assert_eq!(&gradients.as_slice()[bias_start..], &[1.0 - 2.0, 0.0, 0.0]);
    let weight_start = bias_start - 3 * 4;
    assert!(
        gradients.as_slice()[weight_start + 4..bias_start]
            .iter()
            .all(|&g| g == 0.0)
    );
}

#[test]
fn backward_of_a_row_prefix_equals_backward_of_that_batch_alone() {
    let network = Mlp::new(&[5, 8, 3], 4).unwrap();
    let input = sample_input(6, 5, 1);
    let output_gradient = sample_input(3, 3, 2);
    let mut workspace = Workspace::new(&network, 6);
    let mut stacked = Gradients::new(&network);
    network.forward_into(&input, 6, &mut workspace);
    network.backward(&input, &mut workspace, &output_gradient, &mut stacked);
    let mut alone = Gradients::new(&network);
    network.forward_into(&input[..15], 3, &mut workspace);
    network.backward(&input[..15], &mut workspace, &output_gradient, &mut alone);
    assert_eq!(stacked, alone);
}

// ---- Separate value stream ------------------------------------------------------

/// One dense layer in `f64`: `[rows, inputs] -> [rows, outputs]`, ReLU when `relu`.
fn dense(input: &[f64], weight: &[f64], bias: &[f64], relu: bool) -> Vec<f64> {
    let (outputs, inputs) = (bias.len(), weight.len() / bias.len());
    input
        .chunks_exact(inputs)
        .flat_map(|row| {
            (0..outputs).map(move |unit| {
                let sum = bias[unit]
                    + (0..inputs)
                        .map(|feature| weight[unit * inputs + feature] * row[feature])
                        .sum::<f64>();
                if relu { sum.max(0.0) } else { sum }
            })
        })
        .collect()
}

/// Rows `rows` and columns `columns` of a `[.., width]` row-major matrix, in `f64`.
fn block(
    matrix: &[f32],
    width: usize,
    rows: core::ops::Range<usize>,
    columns: core::ops::Range<usize>,
) -> Vec<f64> {
    rows.flat_map(|row| {
        columns
            .clone()
            .map(move |column| f64::from(matrix[row * width + column]))
    })
    .collect()
}

/// `[5, 6, 4, 3]` as two towers: the advantage MLP `5 -> 6 -> 4 -> 3` and the value MLP
/// `5 -> 6 -> 4 -> 1`, written out here from the stored blocks, then
/// `Q = V + A - mean A`.
fn two_towers(network: &Mlp, input: &[f64]) -> Vec<f64> {
    let to_f64 = |values: &[f32]| values.iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
    let (w0, b0) = (network.weight(0), to_f64(network.bias(0)));
    let (w1, b1) = (network.weight(1), to_f64(network.bias(1)));
    let (w2, b2) = (network.weight(2), to_f64(network.bias(2)));
    let advantage = {
        let h = dense(input, &block(w0, 5, 0..6, 0..5), &b0[..6], true);
        let h = dense(&h, &block(w1, 12, 0..4, 0..6), &b1[..4], true);
        dense(&h, &block(w2, 8, 1..4, 0..4), &b2[1..], false)
    };
    let value = {
        let h = dense(input, &block(w0, 5, 6..12, 0..5), &b0[6..], true);
        let h = dense(&h, &block(w1, 12, 4..8, 6..12), &b1[4..], true);
        dense(&h, &block(w2, 8, 0..1, 4..8), &b2[..1], false)
    };
    advantage
        .chunks_exact(3)
        .zip(&value)
        .flat_map(|(a, &v)| {
            let mean = a.iter().sum::<f64>() / 3.0;
            a.iter().map(move |&a| v + a - mean)
        })
        .collect()
}

/// Every stored weight off the blocks of `[5, 6, 4, 3]`'s separate streams.
fn off_block_weights(network: &Mlp) -> Vec<f32> {
    let (w1, w2) = (network.weight(1), network.weight(2));
    let mut off = block(w1, 12, 0..4, 6..12);
    off.extend(block(w1, 12, 4..8, 0..6));
    off.extend(block(w2, 8, 0..1, 0..4));
    off.extend(block(w2, 8, 1..4, 4..8));
    off.into_iter().map(|value| value as f32).collect()
}

#[test]
fn separate_value_stream_forward_is_the_two_towers() {
    let network = Mlp::dueling_separate(&[5, 6, 4, 3], 21).unwrap();
    assert_eq!(network.layer_sizes(), &[5, 12, 8, 3]);
    assert_eq!(network.head(), Head::Dueling);
    assert_eq!(network.value_stream(), ValueStream::Separate);
    assert!(off_block_weights(&network).iter().all(|&w| w == 0.0));
    // Each block is drawn with its own fan-in: layer 1's blocks read 6 units, not 12.
    let on_block = block(network.weight(1), 12, 0..4, 0..6);
    let bound = 1.0 / 6f64.sqrt();
    assert!(on_block.iter().all(|w| w.abs() <= bound));
    assert!(on_block.iter().any(|w| w.abs() > 1.0 / 12f64.sqrt()));
    let input = sample_input(7, 5, 3);
    let q = network.predict(&input, 7);
    let input64: Vec<f64> = input.iter().map(|&v| f64::from(v)).collect();
    let expected = two_towers(&network, &input64);
    assert_eq!(q.len(), expected.len());
    for (index, (&q, &expected)) in q.iter().zip(&expected).enumerate() {
        assert!(
            (f64::from(q) - expected).abs() < 1e-5,
            "{index}: {q} vs {expected}"
        );
    }
    assert!(
        Mlp::dueling_separate(&[5, 3], 0).is_err(),
        "no hidden layer"
    );
}

/// The gradient of `sum_i c_i Q_i` against central finite differences of the two-tower
/// computation on every parameter of either stream; the weights off the blocks are no
/// stream's parameters and get exactly zero.
#[test]
fn separate_value_stream_gradients_match_finite_differences() {
    let network = Mlp::dueling_separate(&[5, 6, 4, 3], 8).unwrap();
    let (rows, input) = (4, sample_input(4, 5, 9));
    let coefficients = sample_input(rows, 3, 10);
    let mut workspace = Workspace::new(&network, rows);
    let mut gradients = Gradients::new(&network);
    network.forward_into(&input, rows, &mut workspace);
    network.backward(&input, &mut workspace, &coefficients, &mut gradients);
    let input64: Vec<f64> = input.iter().map(|&v| f64::from(v)).collect();
    let objective = |network: &Mlp| -> f64 {
        two_towers(network, &input64)
            .iter()
            .zip(&coefficients)
            .map(|(q, &c)| q * f64::from(c))
            .sum()
    };
    let mut ones = vec![1.0; network.parameters().len()];
    network.zero_off_blocks(&mut ones);
    let mut checked = 0;
    for (index, &on_block) in ones.iter().enumerate() {
        let gradient = f64::from(gradients.as_slice()[index]);
        if on_block == 0.0 {
            assert_eq!(gradient, 0.0, "off-block parameter {index}");
            continue;
        }
        let mut plus = network.clone();
        let mut minus = network.clone();
        let value = network.parameters()[index];
        plus.parameters_mut()[index] = value + 1e-3;
        minus.parameters_mut()[index] = value - 1e-3;
        let step = f64::from(plus.parameters()[index]) - f64::from(minus.parameters()[index]);
        let numeric = (objective(&plus) - objective(&minus)) / step;
        assert!(
            (numeric - gradient).abs() < 1e-3 * (1.0 + numeric.abs()),
            "parameter {index}: backward {gradient} vs finite differences {numeric}"
        );
        checked += 1;
    }
    assert!(checked > 100, "{checked} parameters checked");
}

/// Adam with clipping and Polyak averaging over a few hundred steps of a regression:
/// the on-block weights move, the off-block ones stay exactly zero (a zero gradient
/// keeps Adam's moments at zero, and its step is `0 / (0 + epsilon)`).
#[test]
fn separate_value_stream_off_block_weights_stay_zero_through_training() {
    let mut network = Mlp::dueling_separate(&[5, 6, 4, 3], 4).unwrap();
    let initial = network.clone();
    let mut target = network.clone();
    let mut adam = super::super::Adam::new(&network, super::super::AdamConfig::default());
    let rows = 16;
    let mut workspace = Workspace::new(&network, rows);
    let mut gradients = Gradients::new(&network);
    let mut q_gradient = vec![0.0; rows * 3];
    for step in 0..300 {
        let input = sample_input(rows, 5, 100 + step);
        let targets = sample_input(rows, 3, 1000 + step);
        let q = network.forward_into(&input, rows, &mut workspace).to_vec();
        super::super::Loss::default().evaluate(&q, &targets, &mut q_gradient);
        network.backward(&input, &mut workspace, &q_gradient, &mut gradients);
        gradients.clip_to_global_norm(0.5);
        adam.step(&mut network, &gradients);
        target.polyak(&network, 0.05).unwrap();
    }
    assert!(off_block_weights(&network).iter().all(|&w| w == 0.0));
    assert!(off_block_weights(&target).iter().all(|&w| w == 0.0));
    let moved = network
        .parameters()
        .iter()
        .zip(initial.parameters())
        .filter(|(now, before)| now != before)
        .count();
    assert!(moved > 100, "only {moved} of 148 on-block parameters moved");
    let mut loaded = network.clone();
    loaded.value_stream = ValueStream::Shared;
    loaded.set_value_stream(ValueStream::Separate).unwrap();
    assert_eq!(loaded, network);
}

#[test]
fn a_network_with_weights_off_the_blocks_is_no_separate_stream() {
    let mut full = Mlp::with_head(&[5, 12, 8, 3], 1, Head::Dueling).unwrap();
    let error = full.set_value_stream(ValueStream::Separate).unwrap_err();
    assert!(error.contains("off the blocks"), "{error}");
    assert_eq!(full.value_stream(), ValueStream::Shared);
    let mut plain = Mlp::new(&[5, 12, 3], 1).unwrap();
    assert!(plain.set_value_stream(ValueStream::Separate).is_err());
    let mut odd = Mlp::with_head(&[5, 7, 3], 1, Head::Dueling).unwrap();
    let error = odd.set_value_stream(ValueStream::Separate).unwrap_err();
    assert!(error.contains("odd width 7"), "{error}");
    let shared = Mlp::with_head(&[5, 12, 8, 3], 1, Head::Dueling).unwrap();
    let mut separate = Mlp::dueling_separate(&[5, 6, 4, 3], 1).unwrap();
    assert!(separate.copy_from(&shared).is_err());
}
