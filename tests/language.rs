//! CLEVR-Play's language goals on real physics, and `igoal render clevr-play`.
//!
//! These need the kernels' venv (`igoal setup`); without it each test prints why it is
//! skipped and passes.

use std::path::{Path, PathBuf};
use std::process::Command;

use igoal::algo::AlgoName;
use igoal::algo::policy::{PolicyMeta, save_policy};
use igoal::env::clevr_play::{ClevrPlay, ClevrPlayConfig, STATE_LEN};
use igoal::env::language::{self, Color, Triple, TripleMask};
use igoal::env::registry::{self, EnvOptions};
use igoal::env::{BatchEnv, Encoding};
use igoal::nn::Mlp;
use igoal::physics::{NQ, python};

use crate::common::random_actions;

/// Why the physics tests cannot run here, if they cannot.
fn no_venv() -> Option<String> {
    let venv = python::venv_path(None);
    python::site_packages(&venv, 3, 11)
        .err()
        .map(|error| format!("skipping: no CLEVR-Play physics venv: {error}"))
}

macro_rules! need_venv {
    () => {
        if let Some(reason) = no_venv() {
            eprintln!("{reason}");
            return;
        }
    };
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn igoal(args: &[&str]) -> (bool, String, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(args)
        .output()
        .unwrap();
    let text = |bytes: &[u8]| String::from_utf8_lossy(bytes).into_owned();
    (
        output.status.success(),
        text(&output.stdout),
        text(&output.stderr),
    )
}

fn png_size(path: &Path) -> (u32, u32) {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    (info.width, info.height)
}

/// The state row env 0 of a fresh one-env batch starts in after `reset(seed)`.
fn reset_row(seed: u64) -> Vec<f32> {
    let mut env =
        registry::make_clevr_play(&"clevr-play".parse().unwrap(), 1, &EnvOptions::default())
            .unwrap();
    env.reset(seed);
    let mut row = vec![0f32; STATE_LEN];
    env.write_states(&mut row);
    row
}

#[test]
fn masks_read_the_spheres_where_the_kernel_keeps_them() {
    need_venv!();
    let n = 32;
    let mut env = ClevrPlay::new(ClevrPlayConfig::default(), n).unwrap();
    env.reset(9);
    let mut before = vec![0f32; n * STATE_LEN];
    let mut after = vec![0f32; n * STATE_LEN];
    let (mut masks, mut new) = (vec![TripleMask::EMPTY; n], vec![TripleMask::EMPTY; n]);
    let mut changed = 0;
    for step in 0..60 {
        env.write_states(&mut before);
        env.step(&random_actions(n, 9, 9, step)).unwrap();
        env.write_states(&mut after);
        // The sphere centres the masks read are the kernel's qpos entries 2..12.
        for i in 0..n {
            let spheres = language::spheres_of_row(&after[i * STATE_LEN..(i + 1) * STATE_LEN]);
            for color in Color::ALL {
                let qpos = &env.qpos()[i * NQ..(i + 1) * NQ];
                let x = color.offset();
                assert_eq!(
                    spheres[color.index()],
                    [qpos[x] as f32, qpos[x + 1] as f32].map(f64::from)
                );
            }
        }
        language::masks(&after, &mut masks);
        language::became_true(&before, &after, &mut new);
        for i in 0..n {
            let row = |rows: &[f32]| rows[i * STATE_LEN..(i + 1) * STATE_LEN].to_vec();
            let old = language::row_mask(&row(&before));
            assert_eq!(masks[i], language::row_mask(&row(&after)));
            assert_eq!(new[i], masks[i] & !old);
            changed += !new[i].is_empty() as usize;
        }
    }
    // Pushed spheres and auto-resets do change relations.
    assert!(changed > 0);
}

#[test]
fn render_draws_the_reset_scene_as_png_and_svg() {
    need_venv!();
    let dir = temp_dir("render");
    let (png, svg) = (dir.join("scene.png"), dir.join("scene.svg"));
    let render = |out: &Path| {
        let out = out.to_str().unwrap();
        igoal(&["render", "clevr-play", "--seed", "5", "--out", out])
    };
    let (ok, stdout, stderr) = render(&png);
    assert!(ok, "{stderr}");
    assert_eq!(png_size(&png), (960, 600));
    // It lists the language goals that hold in the reset state, in index order.
    let listed: Vec<Triple> = stdout
        .lines()
        .skip(1)
        .map(|line| {
            let compact: Vec<&str> = line.split_whitespace().take(3).collect();
            compact.join(" ").parse().unwrap()
        })
        .collect();
    let expected: Vec<Triple> = language::row_mask(&reset_row(5)).iter().collect();
    assert_eq!(listed, expected, "{stdout}");
    let (ok, _, stderr) = render(&svg);
    assert!(ok, "{stderr}");
    let doc = std::fs::read_to_string(&svg).unwrap();
    let parsed = roxmltree::Document::parse(&doc).expect("well-formed SVG");
    let fills: Vec<String> = parsed
        .descendants()
        .filter(|node| node.has_tag_name("circle"))
        .filter_map(|node| node.attribute("fill").map(str::to_ascii_lowercase))
        .collect();
    for color in Color::ALL {
        let [r, g, b] = color.rgb();
        let hex = format!("#{r:02x}{g:02x}{b:02x}");
        assert!(
            fills.contains(&hex),
            "no {color} circle ({hex}) in {fills:?}"
        );
    }
    let (ok, _, stderr) = igoal(&[
        "render",
        "clevr-play",
        "--out",
        dir.join("scene.jpg").to_str().unwrap(),
    ]);
    assert!(!ok && stderr.contains(".png, .svg or .gif"), "{stderr}");
    // A GIF animates an episode, so it needs a policy to act.
    let (ok, _, stderr) = igoal(&[
        "render",
        "clevr-play",
        "--out",
        dir.join("scene.gif").to_str().unwrap(),
    ]);
    assert!(!ok && stderr.contains("--snapshot"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn render_with_a_snapshot_draws_a_greedy_path() {
    need_venv!();
    let dir = temp_dir("render-snapshot");
    // An untrained network of CLEVR-Play's shape: 24 + 2 inputs, 9 Q-values.
    let network = Mlp::new(&[26, 16, 9], 4).unwrap();
    let meta = PolicyMeta {
        env_id: "clevr-play".into(),
        adversary: "none".into(),
        encoding: Encoding::Raw,
        algo: AlgoName::Her,
        training_step: 0,
        seed: 4,
        config_hash: "test".into(),
        parent_run: None,
    };
    let snapshot = dir.join("policy.safetensors");
    save_policy(&snapshot, &network, &meta).unwrap();
    let out = dir.join("episode.png");
    let render = |snapshot: &Path, extra: &[&str]| {
        let (out, snapshot) = (out.to_str().unwrap(), snapshot.to_str().unwrap());
        let mut args = vec!["render", "clevr-play", "--out", out, "--snapshot", snapshot];
        args.extend(extra);
        igoal(&args)
    };
    let (ok, stdout, stderr) = render(&snapshot, &["--seed", "2", "--steps", "12"]);
    assert!(ok, "{stderr}");
    assert!(stdout.starts_with("wrote"), "{stdout}");
    assert_eq!(png_size(&out), (960, 600));
    // To a GIF: the reset and one frame per step, each the same size, looping.
    let gif = dir.join("episode.gif");
    let (ok, stdout, stderr) = igoal(&[
        "render",
        "clevr-play",
        "--out",
        gif.to_str().unwrap(),
        "--snapshot",
        snapshot.to_str().unwrap(),
        "--seed",
        "2",
        "--steps",
        "12",
    ]);
    assert!(ok, "{stderr}");
    let frames = gif_frames(&gif);
    assert!(
        stdout.contains(&format!("({} frames)", frames.len())),
        "{stdout}"
    );
    // 12 steps unless the episode ended first (an untrained policy rarely reaches).
    assert!((2..=13).contains(&frames.len()), "{} frames", frames.len());
    assert!(frames.iter().all(|&size| size == (800, 500)), "{frames:?}");
    // A snapshot of another env is refused, naming both.
    let meta = PolicyMeta {
        env_id: "digitflip:4,2".into(),
        ..meta
    };
    let other = dir.join("other.safetensors");
    save_policy(&other, &Mlp::new(&[20, 8, 2], 1).unwrap(), &meta).unwrap();
    let (ok, _, stderr) = render(&other, &[]);
    assert!(!ok && stderr.contains("digitflip:4,2"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The sizes of an animated GIF's frames.
fn gif_frames(path: &Path) -> Vec<(u16, u16)> {
    let file = std::fs::File::open(path).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::Indexed);
    let mut decoder = options.read_info(file).unwrap();
    let mut sizes = Vec::new();
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        sizes.push((frame.width, frame.height));
    }
    sizes
}
