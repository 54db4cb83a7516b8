//! `igoal render`: pictures of an env from its state rows alone. CLEVR-Play's top-down
//! scene (spheres, player and path, goal, the language goals that hold) after a reset or a
//! greedy episode of a snapshot, as PNG, SVG or an animated GIF (`figures::SceneFigure`).

use std::path::Path;

use crate::algo::policy::FrozenPolicy;
use crate::config_enum::ConfigName;
use crate::env::clevr_play::{ARENA_X, ARENA_Y, GOAL_LEN, OBJECT_RADIUS, PLAYER_RADIUS, STATE_LEN};
use crate::env::registry::{self, EnvOptions};
use crate::env::{BatchEnv, RowCodec, language};
use crate::error::{Error, Result};
use crate::figures::{
    Bounds, Color, Disc, DiscLabel, Figure as _, GoalMark, SceneFigure, ScenePath,
};
use crate::nn::InferenceWorkspace;

/// What `igoal render clevr-play` draws: the env reset with `seed`, with `options`, and with
/// a snapshot stepped greedily from there (at most `steps` steps, else until the episode
/// ends), into `out` (PNG or SVG: the end; GIF: a frame per step).
pub struct ClevrPlayRequest<'a> {
    pub seed: u64,
    pub out: &'a Path,
    pub snapshot: Option<&'a Path>,
    pub steps: Option<u32>,
    pub options: EnvOptions,
}

/// What [`clevr_play`] drew: every state of the episode (the reset's first) and whether
/// `out` is a GIF of them.
pub struct Rendered {
    pub states: Vec<[f32; STATE_LEN]>,
    pub gif: bool,
}

/// `igoal render clevr-play`: one env reset with the seed (and, with a snapshot, stepped
/// greedily), drawn from its state rows and goal: one picture (PNG or SVG) of the end, or
/// with a `.gif` out, one frame per step.
pub fn clevr_play(args: &ClevrPlayRequest) -> Result<Rendered> {
    let extension = args.out.extension().and_then(|e| e.to_str());
    if !matches!(extension, Some("png" | "svg" | "gif")) {
        return Err(Error::parameter(
            "--out",
            format!("{}: write a .png, .svg or .gif file", args.out.display()),
        ));
    }
    let gif = extension == Some("gif");
    if gif && args.snapshot.is_none() {
        return Err(Error::parameter(
            "--out",
            format!(
                "{}: a GIF animates an episode; give --snapshot FILE (a policy trained on \
                 clevr-play) or write a .png / .svg of the reset",
                args.out.display()
            ),
        ));
    }
    let mut env =
        registry::make_clevr_play(&registry::EnvKind::ClevrPlay.into(), 1, &args.options)?;
    env.reset(args.seed);
    let (mut state, mut goal) = ([0f32; STATE_LEN], [0f32; GOAL_LEN]);
    env.write_states(&mut state);
    env.write_goals(&mut goal);
    // Every state of the episode, the reset's first.
    let mut states = vec![state];
    let mut outcome = "not done";
    if let Some(file) = args.snapshot {
        let policy = FrozenPolicy::load(file, env.spec())?;
        let mut workspace = InferenceWorkspace::new(policy.network(), 1);
        let mut input = vec![0f32; env.spec().encoded_len(policy.encoding()).input()];
        let mut action = [0u32];
        for _ in 0..args.steps.unwrap_or(u32::MAX) {
            env.codec()
                .encode(&state, &goal, policy.encoding(), &mut input);
            policy.act(&input, 1, &mut workspace, &mut action);
            env.step(&action)?;
            let done = env.terminated()[0] || env.truncated()[0];
            if done {
                state.copy_from_slice(env.final_states());
                outcome = if env.terminated()[0] {
                    "reached"
                } else {
                    "truncated"
                };
            } else {
                env.write_states(&mut state);
            }
            states.push(state);
            if done {
                break;
            }
        }
    }
    let success_radius = env.config().success_radius;
    let title = |steps: usize| match &args.snapshot {
        None => format!("CLEVR-Play, seed {}, after reset", args.seed),
        Some(_) if steps + 1 < states.len() => {
            format!("CLEVR-Play, seed {}: greedy step {steps}", args.seed)
        }
        Some(_) => format!(
            "CLEVR-Play, seed {}: {steps} greedy steps ({outcome})",
            args.seed
        ),
    };
    let scene =
        |upto: usize| clevr_play_scene(&states[..=upto], &goal, success_radius, title(upto));
    let last = states.len() - 1;
    if gif {
        let frames: Vec<_> = (0..=last)
            .map(|upto| {
                let mut frame = scene(upto);
                (frame.width, frame.height) = (800, 500);
                frame
            })
            .collect();
        SceneFigure::write_gif(&frames, 200, args.out)?;
    } else if extension == Some("svg") {
        scene(last).write_svg(args.out)?;
    } else {
        scene(last).write_png(args.out)?;
    }
    Ok(Rendered { states, gif })
}

/// The top-down picture of CLEVR-Play after `states` (the reset's state first, the current
/// one last): the spheres where they are (faint where they started, if they moved), the
/// player and its path, the goal, and the language goals that hold.
pub fn clevr_play_scene(
    states: &[[f32; STATE_LEN]],
    goal: &[f32],
    success_radius: f32,
    title: String,
) -> SceneFigure {
    let (start, state) = (&states[0], &states[states.len() - 1]);
    let walls = Bounds::new(ARENA_X, ARENA_Y).grown(OBJECT_RADIUS);
    let mut figure = SceneFigure::new(title, walls);
    figure.arena = Some((
        Bounds::new(ARENA_X, ARENA_Y),
        "sphere centres and goals stay in".into(),
    ));
    let at = |row: &[f32], offset: usize| [row[offset] as f64, row[offset + 1] as f64];
    for sphere in language::Color::ALL {
        let [r, g, b] = sphere.rgb();
        let (from, to) = (at(start, sphere.offset()), at(state, sphere.offset()));
        if (from[0] - to[0]).hypot(from[1] - to[1]) > 1e-3 {
            let mut ghost = Disc::new("", from, OBJECT_RADIUS, Color::rgb(r, g, b));
            ghost.opacity = 0.3;
            figure.discs.push(ghost);
        }
        figure.discs.push(Disc::new(
            sphere.name(),
            to,
            OBJECT_RADIUS,
            Color::rgb(r, g, b),
        ));
    }
    let mut player = Disc::new(
        format!("player (r = {PLAYER_RADIUS} m)"),
        at(state, 0),
        PLAYER_RADIUS,
        Color::rgb(45, 45, 45),
    );
    player.label_at = DiscLabel::Legend;
    figure.discs.push(player);
    figure.goal = Some(GoalMark {
        label: format!("goal, success radius {success_radius} m"),
        center: [goal[0] as f64, goal[1] as f64],
        radius: success_radius as f64,
        color: Color::rgb(255, 128, 0),
    });
    if states.len() > 1 {
        figure.paths.push(ScenePath {
            label: "player path".into(),
            points: states.iter().map(|row| at(row, 0)).collect(),
            color: Color::rgb(45, 45, 45),
        });
    }
    // The language goals that hold now, a line per subject.
    let holds = language::row_mask(state);
    let when = if states.len() > 1 { " now" } else { "" };
    figure.notes.push(format!("spheres: r = {OBJECT_RADIUS} m"));
    figure
        .notes
        .push(format!("{} language goals hold{when}:", holds.len()));
    for subject in language::Color::ALL {
        let facts: Vec<String> = holds
            .iter()
            .filter(|triple| triple.subject() == subject)
            .map(|triple| format!("{} {}", triple.relation(), triple.anchor()))
            .collect();
        if !facts.is_empty() {
            figure
                .notes
                .push(format!("  {subject}: {}", facts.join(", ")));
        }
    }
    figure
}
