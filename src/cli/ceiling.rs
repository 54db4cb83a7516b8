//! `igoal ceiling`: DigitFlip's exact success ceiling (and CLEVR-Play's Monte Carlo one) as a table.

use clap::Args;
use igoal::env::registry;
use igoal::env::{Adversary, AntiGoal};

use super::print_json;

#[derive(Args)]
pub(crate) struct CeilingArgs {
    /// A DigitFlip id (digitflip:N,R, or digitflip:easy, digitflip:medium, digitflip:hard),
    /// or clevr-play (Monte Carlo of its scripted controller).
    env: String,
    /// Adversary acting after the agent: none, random, competent, snapshot:FILE (a frozen
    /// network acting greedily; a bare FILE.safetensors too), pool:DIR (one drawn per episode),
    /// worst (whichever action leaves the agent least: the game's minimax value, exact DP only).
    #[arg(long, default_value = "none", value_parser = igoal::ceiling::parse_adversary)]
    adversary: igoal::ceiling::Opponent,
    /// Competent adversary's target (and the goal a snapshot adversary reads): farthest or
    /// halfway.
    #[arg(long, default_value = "farthest")]
    anti_goal: AntiGoal,
    /// Step limits, comma-separated (default: the env's own, n (r + 1) + n).
    #[arg(long, value_delimiter = ',', conflicts_with = "limit_multiplier")]
    max_steps: Option<Vec<u32>>,
    /// Step limits as multiples of the default one, rounded up, e.g. 1,1.5,2,3,4.
    #[arg(long, value_delimiter = ',')]
    limit_multiplier: Option<Vec<f64>>,
    /// auto (exact up to 2^25 DP states per layer, else Monte Carlo), exact, monte-carlo.
    #[arg(long, default_value = "auto")]
    method: igoal::ceiling::MethodChoice,
    /// Monte Carlo episodes per limit.
    #[arg(long, default_value_t = igoal::ceiling::DEFAULT_EPISODES)]
    episodes: u64,
    /// Monte Carlo reset seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub(crate) fn ceiling(args: &CeilingArgs) -> igoal::Result<()> {
    use igoal::ceiling::{Limits, Method, Request};
    let limits = match (&args.max_steps, &args.limit_multiplier) {
        (Some(steps), _) => Limits::Steps(steps.clone()),
        (None, Some(multipliers)) => Limits::Multipliers(multipliers.clone()),
        (None, None) => Limits::Default,
    };
    let request = Request {
        anti_goal: args.anti_goal,
        limits,
        method: args.method,
        episodes: args.episodes,
        seed: args.seed,
        ..Request::new(&registry::parse(&args.env)?, args.adversary.clone())
    };
    let ceilings = igoal::ceiling::ceilings(&request)?;
    if args.json {
        print_json(&ceilings);
        return Ok(());
    }
    let first = &ceilings[0];
    let against = match &first.anti_goal {
        Some(anti_goal) => format!("{} (anti-goal {anti_goal})", first.adversary),
        None => first.adversary.clone(),
    };
    let method = match first.method {
        Method::Exact => format!("exact DP over {} states per layer", first.states),
        Method::MonteCarlo if first.states == 0 => format!(
            "Monte Carlo of the scripted controller in the env, {} episodes per limit, 95% \
             Wilson interval (a lower bound: a continuous state has no exact optimum)",
            args.episodes
        ),
        Method::MonteCarlo => {
            let learned = matches!(
                args.adversary,
                igoal::ceiling::Opponent::Env(Adversary::Snapshot(_) | Adversary::Pool(_))
            );
            format!(
                "Monte Carlo of the greedy solver in the env, {} episodes per limit, 95% \
                 Wilson interval (a lower bound: no exact optimum; {} DP states per layer, \
                 the exact bound {})",
                args.episodes,
                if first.states == u64::MAX {
                    "more than 2^64".to_string()
                } else {
                    first.states.to_string()
                },
                if learned {
                    igoal::ceiling::MAX_TABLE_STATES
                } else {
                    igoal::ceiling::MAX_EXACT_STATES
                }
            )
        }
    };
    println!("{} against {against}: {method}", first.env);
    if let Some(note) = &first.note {
        println!("  {note}");
    }
    let length = |length: Option<f64>| length.map_or("-".to_string(), |l| format!("{l:.2}"));
    println!(
        "{:>9} {:>9} {:>9} {:>9} {:>9} {:>9}  method",
        "max_steps", "x default", "optimum", "length", "greedy", "length"
    );
    for ceiling in &ceilings {
        let optimum = ceiling
            .optimum
            .map_or("-".to_string(), |value| format!("{value:.4}"));
        let greedy = match ceiling.greedy_ci95 {
            Some([low, high]) => format!("{:.4} ({low:.4}-{high:.4})", ceiling.greedy),
            None => format!("{:.4}", ceiling.greedy),
        };
        println!(
            "{:>9} {:>9.2} {:>9} {:>9} {:>9} {:>9}  {}",
            ceiling.max_steps,
            ceiling.multiplier,
            optimum,
            length(ceiling.optimum_mean_length),
            greedy,
            length(ceiling.greedy_mean_length),
            match ceiling.method {
                Method::Exact => "exact",
                Method::MonteCarlo => "monte-carlo",
            }
        );
    }
    Ok(())
}
