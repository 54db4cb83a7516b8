//! EHER on the population: [`JaxPopulation::score_pairs`] against the faer scorer
//! ([`QAgent::td_errors`]) on the same pairs and parameters.

use super::JaxPopulation;
use crate::algo::{Algo, DqnConfig, EvalConfig, QAgent, RndConfig, Trainer, TrainerConfig};
use crate::env::{DigitFlip, registry};
use crate::replay::{HindsightSampler, PairBatch, UniformSelector};
use crate::rng::{Stream, StreamKey};

/// A faer EHER trainer on DigitFlip(4,2) after `steps` env steps (its replay holds MOVEs,
/// whose candidates share a pair row, and its networks have trained a little).
fn trained(seed: u64, gamma: f32, dueling: bool, steps: u64) -> Trainer<DigitFlip> {
    let options = Default::default();
    let id = "digitflip:4,2".parse().unwrap();
    let env = registry::make_digit_flip(&id, 4, &options).unwrap();
    let eval_env = registry::make_digit_flip(&id, 4, &options).unwrap();
    let config = TrainerConfig {
        algo: Algo::Eher,
        dqn: DqnConfig {
            hidden: vec![32, 16],
            dueling,
            gamma,
            buffer_size: 5_000,
            learning_starts: 200,
            ..DqnConfig::default()
        },
        rnd: RndConfig::default(),
        eval: EvalConfig {
            interval: 0,
            ..EvalConfig::default()
        },
        steps,
        seed,
    };
    let mut trainer = Trainer::new(config, env, eval_env).unwrap();
    while trainer.env_steps() < steps {
        trainer.step().unwrap();
    }
    trainer
}

/// Candidate pairs of one batch drawn from `trainer`'s replay.
fn pairs(trainer: &Trainer<DigitFlip>, seed: u64) -> PairBatch<u8> {
    let buffer = trainer.replay();
    let dqn = &trainer.config().dqn;
    let rows = dqn.batch_size;
    let mut sampler = HindsightSampler::new(dqn.relabel, rows).unwrap();
    let mut batch = crate::replay::LearnerBatch::new(buffer, dqn.encoding, rows).unwrap();
    let mut stream = Stream::new(StreamKey::new(&[seed, 7]));
    sampler
        .sample(buffer, &mut stream, &mut UniformSelector, &mut batch)
        .unwrap();
    let mut pairs =
        PairBatch::new(buffer, dqn.encoding, rows, rows * buffer.max_episode_len()).unwrap();
    buffer
        .fill_pairs(sampler.transitions(), sampler.candidates(), &mut pairs)
        .unwrap();
    pairs
}

fn faer_scores(agent: &mut QAgent, pairs: &PairBatch<u8>) -> Vec<f32> {
    let mut scores = vec![0.0; pairs.len()];
    agent.td_errors(pairs, &mut scores).unwrap();
    scores
}

fn assert_close(what: &str, jax: &[f32], faer: &[f32]) {
    assert_eq!(jax.len(), faer.len(), "{what}: lengths");
    for (index, (a, b)) in jax.iter().zip(faer).enumerate() {
        assert!(
            (a - b).abs() <= 1e-5,
            "{what}: pair {index}: JAX {a}, faer {b}"
        );
    }
}

/// Three members trained apart on faer (their online and target networks differ), each
/// with its own discount, member 2 with no pairs in the first call, the plain and the
/// dueling head: the population's scores are faer's to 1e-5.
#[test]
fn population_pair_scores_are_faers_td_errors() {
    let venv = crate::venv::venv_path(None);
    for dueling in [false, true] {
        let gammas = [0.9f32, 0.98, 0.5];
        let mut trainers: Vec<Trainer<DigitFlip>> = (0..3)
            .map(|member| trained(member as u64, gammas[member], dueling, 600))
            .collect();
        let population = {
            let agents: Vec<&QAgent> = trainers.iter().map(Trainer::agent).collect();
            JaxPopulation::from_agents(&agents, &trainers[0].config().dqn, None, &venv).unwrap()
        };
        let batches: Vec<PairBatch<u8>> = trainers
            .iter()
            .enumerate()
            .map(|(member, trainer)| pairs(trainer, member as u64))
            .collect();
        assert!(batches.iter().all(|batch| batch.len() > 10));
        // A shared row (a MOVE's candidate) is what makes DigitFlip's pairs interesting.
        assert!(
            batches
                .iter()
                .any(|batch| batch.candidate_rows().len() > batch.len())
        );
        let chosen = [Some(&batches[0]), Some(&batches[1]), None];
        let jax = population.score_pairs(&gammas, &chosen).unwrap();
        assert!(jax[2].is_empty());
        for member in 0..2 {
            let faer = faer_scores(trainers[member].agent_mut(), &batches[member]);
            assert!(faer.iter().any(|&score| score > 0.0));
            assert_close(
                &format!("dueling {dueling}, member {member}"),
                &jax[member],
                &faer,
            );
        }
        // Every member scored, all with pairs of different counts (padding differs).
        let all: Vec<Option<&PairBatch<u8>>> = batches.iter().map(Some).collect();
        let jax = population.score_pairs(&gammas, &all).unwrap();
        for (member, trainer) in trainers.iter_mut().enumerate() {
            let faer = faer_scores(trainer.agent_mut(), &batches[member]);
            assert_close(
                &format!("dueling {dueling}, all, member {member}"),
                &jax[member],
                &faer,
            );
        }
    }
}

/// Nothing to score is no call and no error; a batch of another width is a named error.
#[test]
fn empty_and_mismatched_pair_batches() {
    let venv = crate::venv::venv_path(None);
    let trainer = trained(0, 0.9, false, 300);
    let population =
        JaxPopulation::from_agents(&[trainer.agent()], &trainer.config().dqn, None, &venv).unwrap();
    let none: [Option<&PairBatch<u8>>; 1] = [None];
    assert_eq!(
        population.score_pairs(&[0.9], &none).unwrap(),
        vec![Vec::<f32>::new()]
    );
    let error = population
        .score_pairs::<u8>(&[0.9, 0.9], &[None, None])
        .unwrap_err()
        .to_string();
    assert!(error.contains("one each"), "{error}");
    let options = Default::default();
    let wide = registry::make_digit_flip(&"digitflip:5,3".parse().unwrap(), 4, &options).unwrap();
    let other = Trainer::new(
        TrainerConfig {
            steps: 300,
            ..trainer.config().clone()
        },
        wide,
        registry::make_digit_flip(&"digitflip:5,3".parse().unwrap(), 4, &options).unwrap(),
    )
    .unwrap();
    let mut other = other;
    while other.env_steps() < 300 {
        other.step().unwrap();
    }
    let batch = pairs(&other, 0);
    let error = population
        .score_pairs(&[0.9], &[Some(&batch)])
        .unwrap_err()
        .to_string();
    assert!(error.contains("floats wide"), "{error}");
}
