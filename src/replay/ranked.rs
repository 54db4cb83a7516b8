//! Ranked relabelling: the paper's Algorithm 1 (EHER), and CHER-RND with another score.
//!
//! For a transition `s_t -> s_{t+1}` of an episode of `T` transitions, the candidates are the
//! goals achieved after each of the steps `t ..= T-1` (the states `s_{t+1} ..= s_T`: the
//! `future` strategy's steps). Algorithm 1 makes `k` picks without replacement; each pick is,
//! with probability `1 - mu(t)`, the remaining candidate of largest score (EHER: the TD error
//! `|R + gamma max_a' Q(s', g, a') - Q(s, g, a)|` of the online network; CHER-RND: the RND
//! novelty of `(s, g)`), else a uniform one among those left. Fewer than `k` candidates means
//! fewer picks.
//!
//! The batched sampler trains every relabelled transition with one goal, so it draws `j`
//! uniform in `0..min(k, m)` (`m` candidates) and takes Algorithm 1's `(j+1)`-th pick: the
//! goals it trains with follow Algorithm 1's output list exactly. The picks are decided before
//! anything is scored, from the stream, in a fixed order per relabelled transition:
//!
//! 1. `j = below(min(k, m))`;
//! 2. for each pick `p` in `0..=j`: one uniform `u` in `[0, 1)`; the pick is *ranked* when
//!    `u >= mu` (Algorithm 1's `rand > mu`, with `mu = 0` always ranked and `mu = 1` never),
//!    else *uniform*, and then one more draw `below(m - p)` names it among the candidates
//!    left, in step order.
//!
//! At episode end ([`CopySelector`], storage-time relabelling) no `j` is drawn: all
//! `min(k, m)` picks are output, in pick order, each drawn as in step 2.
//!
//! So the stream is consumed identically whatever the scores are, and a transition whose
//! `j + 1` picks are all uniform is not scored at all (with `mu = 0.5` and `k = 4` that skips
//! about a third of the relabelled transitions; with `mu = 1`, which is HER's distribution,
//! every one). The scored transitions' candidates go to the [`PairScorer`] as one batch
//! ([`ReplayBuffer::fill_pairs`]); then each transition's picks are replayed: a ranked pick
//! takes the largest score among the candidates left (ties to the earlier step), a uniform
//! one the drawn index among them.

use std::fmt;

use super::batch::PairBatch;
use super::buffer::{ReplayBuffer, SampledTransitions};
use super::relabel::{
    CandidateBatch, CopyList, CopySelector, GoalChoice, GoalSelector, SelectContext, stream_f64,
};
use crate::config_enum::{ConfigName, config_enum};
use crate::env::{Encoding, RowElement};
use crate::error::{Error, Result};
use crate::rng::Stream;

/// The mix-in probability `mu(t)` of Algorithm 1: how often a pick is uniform instead of
/// ranked. In TOML, `mu = 0.5` (constant), `mu = "increasing"` (linear 0 -> 1 over the run's
/// steps) or `mu = "decreasing"` (1 -> 0). `mu = 1` is HER; `mu = 0` ranks every pick.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum MixIn {
    Constant(f64),
    Linear(Ramp),
}

config_enum! {
    /// A linear mix-in schedule over the run.
    #[names = "lowercase"]
    pub enum Ramp {
        /// `mu(t) = t / steps`.
        Increasing,
        /// `mu(t) = 1 - t / steps`.
        Decreasing,
    }
}

impl ConfigName for Ramp {
    const PARAMETER: &'static str = "relabel.mu";
}

impl Default for MixIn {
    /// The paper's "combined" strategy, used in all its EHER figures.
    fn default() -> Self {
        MixIn::Constant(0.5)
    }
}

impl MixIn {
    /// `mu` at `progress = t / steps` of the run, in `[0, 1]`.
    pub fn at(self, progress: f64) -> f64 {
        let progress = progress.clamp(0.0, 1.0);
        match self {
            MixIn::Constant(mu) => mu,
            MixIn::Linear(Ramp::Increasing) => progress,
            MixIn::Linear(Ramp::Decreasing) => 1.0 - progress,
        }
    }

    pub fn validate(self) -> Result<()> {
        match self {
            MixIn::Constant(mu) if !(0.0..=1.0).contains(&mu) => Err(Error::parameter(
                "relabel.mu",
                format!(
                    "{mu} is not a probability; use a number in [0, 1] (the paper: 0.5), \
                     \"increasing\" or \"decreasing\""
                ),
            )),
            _ => Ok(()),
        }
    }
}

impl std::str::FromStr for MixIn {
    type Err = Error;
    /// `0.5`, `increasing` or `decreasing` (the CLI's `--mu`).
    fn from_str(text: &str) -> Result<Self> {
        let text = text.trim();
        let mu = match (text.parse(), text.parse()) {
            (Ok(ramp), _) => MixIn::Linear(ramp),
            (_, Ok(mu)) => MixIn::Constant(mu),
            _ => {
                let ramps = <Ramp as strum::VariantNames>::VARIANTS.join(", ");
                return Err(Error::parameter(
                    "relabel.mu",
                    format!("`{text}` is not a number in [0, 1] nor one of {ramps}"),
                ));
            }
        };
        mu.validate()?;
        Ok(mu)
    }
}

impl fmt::Display for MixIn {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MixIn::Constant(mu) => write!(f, "{mu}"),
            MixIn::Linear(ramp) => write!(f, "{ramp}"),
        }
    }
}

/// Scores every (transition, candidate goal) pair with the learner's current networks: EHER's
/// TD errors ([`crate::algo::QAgent`]), CHER-RND's novelty ([`crate::algo::rnd::Rnd`]).
pub trait PairScorer<E: RowElement> {
    /// Writes one finite score per pair (`scores.len() == pairs.len()`); larger ranks first.
    fn score(&mut self, pairs: &PairBatch<E>, scores: &mut [f32]) -> Result<()>;
}

/// Counts of a ranked selector's picks since the last [`RankedSelector::take_stats`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PickStats {
    /// Relabelled transitions (one trained pick each).
    pub picks: u64,
    /// Of those, picks made by ranking rather than uniformly.
    pub ranked: u64,
    /// (transition, candidate goal) pairs scored (candidates with the previous candidate's
    /// goal share its score and are not counted).
    pub scored_pairs: u64,
}

impl PickStats {
    /// Fraction of picks made by ranking (NaN before any pick).
    pub fn ranked_fraction(&self) -> f64 {
        if self.picks == 0 {
            f64::NAN
        } else {
            self.ranked as f64 / self.picks as f64
        }
    }
}

/// One pick of Algorithm 1, decided from the stream before anything is scored.
#[derive(Clone, Copy, Debug, Default)]
struct Pick {
    ranked: bool,
    /// For a uniform pick: its index among the candidates left, in step order.
    among_left: u32,
}

/// Algorithm 1 over a batch, for any [`PairScorer`]. Every buffer is sized at construction
/// for `batch_size` transitions of at most the env's step limit candidates each, so a batch
/// allocates nothing.
pub struct RankedSelector<E: RowElement> {
    mu: MixIn,
    k: u32,
    /// Per transition: `j` (the pick it trains with), and its picks `0..=j` at
    /// `picks[transition * k ..]`.
    trained_pick: Vec<u32>,
    picks: Vec<Pick>,
    /// The candidates of the transitions that need scores (others empty).
    scored: CandidateBatch,
    pairs: PairBatch<E>,
    scores: Vec<f32>,
    /// Per-transition scratch: each candidate's score, and which are taken.
    local_scores: Vec<f32>,
    taken: Vec<bool>,
    stats: PickStats,
    /// Set by [`prepare`](RankedSelector::prepare) to the batch's transition count: its
    /// picks are decided and its pairs filled, to be scored elsewhere, and the next
    /// selection replays them.
    prepared: Option<usize>,
}

impl<E: RowElement> RankedSelector<E> {
    /// A selector for batches of up to `batch_size` transitions of `buffer`'s env, encoding
    /// candidate pairs with `encoding` (the scorer's networks' input).
    pub fn new(
        buffer: &ReplayBuffer<E>,
        encoding: Encoding,
        batch_size: usize,
        k: u32,
        mu: MixIn,
    ) -> Result<Self> {
        mu.validate()?;
        if k == 0 {
            return Err(Error::parameter(
                "relabelling k",
                "0 picks per transition; use k >= 1 (the paper: 4)",
            ));
        }
        let max_candidates = buffer.max_episode_len();
        Ok(RankedSelector {
            mu,
            k,
            trained_pick: vec![0; batch_size],
            picks: vec![Pick::default(); batch_size * k as usize],
            scored: CandidateBatch::with_capacity(batch_size),
            pairs: PairBatch::new(buffer, encoding, batch_size, batch_size * max_candidates)?,
            scores: vec![0.0; batch_size * max_candidates],
            local_scores: Vec::with_capacity(max_candidates),
            taken: Vec::with_capacity(max_candidates),
            stats: PickStats::default(),
            prepared: None,
        })
    }

    pub fn mu(&self) -> MixIn {
        self.mu
    }

    /// The counts since the last call, then zero.
    pub fn take_stats(&mut self) -> PickStats {
        std::mem::take(&mut self.stats)
    }

    /// The counts since the last [`take_stats`](Self::take_stats) (a checkpoint keeps
    /// them; everything else in a selector is scratch).
    pub fn stats(&self) -> PickStats {
        self.stats
    }

    /// Continues counting from `stats` (a resumed checkpoint).
    pub fn set_stats(&mut self, stats: PickStats) {
        self.stats = stats;
    }

    /// The pairs of the last batch's scored transitions and their scores (empty when no
    /// pick was ranked).
    pub fn last_scored(&self) -> (&PairBatch<E>, &[f32]) {
        (&self.pairs, &self.scores[..self.pairs.len()])
    }
}

/// Which of Algorithm 1's picks a ranked selector outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Output {
    /// The `(j + 1)`-th pick, `j` uniform in `0..min(k, m)`: one trained goal per
    /// transition (sampling time).
    DrawnPick,
    /// All `min(k, m)` picks: the copies stored at episode end.
    AllPicks,
}

impl<E: RowElement> RankedSelector<E> {
    /// Algorithm 1 over `candidates`: decides the picks from the stream, scores what needs
    /// scores in one batch, then replays each transition's picks, handing `emit` every pick
    /// `output` asks for as `(transition, choice)` in transition order (and each
    /// transition's picks in pick order).
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        buffer: &ReplayBuffer<E>,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        context: &mut SelectContext<'_, E>,
        output: Output,
        mut emit: impl FnMut(usize, GoalChoice) -> Result<()>,
    ) -> Result<()> {
        let count = candidates.len();
        match self.prepared.take() {
            // Picks decided and pairs filled by `prepare`, their scores set by `set_scores`.
            Some(prepared) if prepared == count && output == Output::DrawnPick => {}
            Some(prepared) => {
                return Err(Error::Message(format!(
                    "a ranked selector prepared for {prepared} sampled transitions was asked \
                     for {output:?} of {count}; prepare, set_scores and select one batch at a \
                     time"
                )));
            }
            None => {
                // 1. Decide every pick from the stream; note which transitions need scores.
                self.decide(candidates, stream, context.progress, output)?;
                // 2. Score the candidates of the transitions with a ranked pick, in one
                //    batch.
                self.pairs.clear();
                if self.scored.total() > 0 {
                    let scorer = context.scorer.as_deref_mut().ok_or_else(|| {
                        Error::Message(
                            "a ranked goal selector (EHER, CHER-RND) was called without a \
                             scorer"
                                .into(),
                        )
                    })?;
                    buffer.fill_pairs(transitions, &self.scored, &mut self.pairs)?;
                    let scores = &mut self.scores[..self.pairs.len()];
                    scorer.score(&self.pairs, scores)?;
                    check_scores(scores)?;
                }
            }
        }
        let total = self.pairs.len();
        let k = self.k as usize;

        // 3. Replay each transition's picks: a ranked one takes the best score left.
        for transition in 0..count {
            let steps = candidates.steps(transition);
            let m = steps.len();
            if m == 0 {
                continue;
            }
            // This transition's candidates' scores (candidates sharing a row share a score).
            self.local_scores.clear();
            let rows = &self.pairs.candidate_rows()[self.scored.pairs(transition)];
            self.local_scores
                .extend(rows.iter().map(|&row| self.scores[row as usize]));
            let scores = &self.local_scores;
            self.taken.clear();
            self.taken.resize(m, false);
            let trained = self.trained_pick[transition] as usize;
            for pick in 0..=trained {
                let Pick { ranked, among_left } = self.picks[transition * k + pick];
                let chosen = if ranked {
                    best_left(scores, &self.taken)
                } else {
                    nth_left(&self.taken, among_left as usize)
                };
                self.taken[chosen] = true;
                if output == Output::AllPicks || pick == trained {
                    self.stats.picks += 1;
                    self.stats.ranked += ranked as u64;
                    emit(
                        transition,
                        GoalChoice::AchievedAt(steps.start + chosen as u32),
                    )?;
                }
            }
        }
        self.stats.scored_pairs += total as u64;
        Ok(())
    }

    /// Step 1 of [`run`](Self::run): decides every pick of `candidates`' transitions from
    /// the stream and notes in `scored` which transitions need scores.
    fn decide(
        &mut self,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        progress: f64,
        output: Output,
    ) -> Result<()> {
        let count = candidates.len();
        if count > self.trained_pick.len() {
            return Err(Error::parameter(
                "ranked selector batch",
                format!(
                    "{count} transitions exceed the {} it was built for",
                    self.trained_pick.len()
                ),
            ));
        }
        let mu = self.mu.at(progress);
        let k = self.k as usize;
        self.scored.clear();
        for transition in 0..count {
            let steps = candidates.steps(transition);
            let m = steps.len();
            if m == 0 {
                self.scored.push(candidates.episodes()[transition], 0..0);
                continue;
            }
            let trained = match output {
                Output::DrawnPick => stream.below(m.min(k) as u64) as usize,
                Output::AllPicks => m.min(k) - 1,
            };
            self.trained_pick[transition] = trained as u32;
            let mut any_ranked = false;
            for pick in 0..=trained {
                let ranked = stream_f64(stream) >= mu;
                let among_left = if ranked {
                    0
                } else {
                    stream.below((m - pick) as u64) as u32
                };
                any_ranked |= ranked;
                self.picks[transition * k + pick] = Pick { ranked, among_left };
            }
            let scored_steps = if any_ranked { steps } else { 0..0 };
            self.scored
                .push(candidates.episodes()[transition], scored_steps);
        }
        Ok(())
    }

    /// The first half of a sampling-time selection whose pairs are scored elsewhere (a
    /// population learner scoring many members' pairs in one call): decides the picks of
    /// `candidates`' transitions from the stream as a selection does and fills the pairs
    /// to score (none when no pick is ranked). Then [`set_scores`](Self::set_scores) with
    /// their scores, and the next [`GoalSelector::select`] (over the same transitions and
    /// candidates) replays the picks without drawing or scoring again: the stream draws
    /// and choices of one selection whose scorer gave those scores.
    pub fn prepare(
        &mut self,
        buffer: &ReplayBuffer<E>,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        progress: f64,
    ) -> Result<&PairBatch<E>> {
        self.prepared = None;
        self.decide(candidates, stream, progress, Output::DrawnPick)?;
        self.pairs.clear();
        if self.scored.total() > 0 {
            buffer.fill_pairs(transitions, &self.scored, &mut self.pairs)?;
        }
        self.prepared = Some(candidates.len());
        Ok(&self.pairs)
    }

    /// The scores of the pairs [`prepare`](Self::prepare) filled, one each (finite).
    pub fn set_scores(&mut self, scores: &[f32]) -> Result<()> {
        let total = self.pairs.len();
        if self.prepared.is_none() || scores.len() != total {
            let what = match self.prepared {
                Some(_) => "the prepared batch",
                None => "no prepared batch",
            };
            return Err(Error::parameter(
                "ranked selector scores",
                format!(
                    "{} scores for the {total} pairs of {what}: score what prepare filled",
                    scores.len()
                ),
            ));
        }
        self.scores[..total].copy_from_slice(scores);
        check_scores(&self.scores[..total])
    }
}

impl<E: RowElement> GoalSelector<E> for RankedSelector<E> {
    fn select(
        &mut self,
        buffer: &ReplayBuffer<E>,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        context: &mut SelectContext<'_, E>,
        choices: &mut [GoalChoice],
    ) -> Result<()> {
        let count = candidates.len().min(choices.len());
        choices[..count].fill(GoalChoice::Original);
        self.run(
            buffer,
            transitions,
            candidates,
            stream,
            context,
            Output::DrawnPick,
            |transition, choice| {
                choices[transition] = choice;
                Ok(())
            },
        )
    }
}

impl<E: RowElement> CopySelector<E> for RankedSelector<E> {
    /// Algorithm 1's `min(k, m)` picks of each transition, in pick order. The list's `k`
    /// must be the selector's own.
    fn select_copies(
        &mut self,
        buffer: &ReplayBuffer<E>,
        transitions: &SampledTransitions,
        candidates: &CandidateBatch,
        stream: &mut Stream,
        context: &mut SelectContext<'_, E>,
        out: &mut CopyList,
    ) -> Result<()> {
        if out.k() != self.k {
            return Err(Error::parameter(
                "relabelling k",
                format!(
                    "{} copies asked of a ranked selector built for k = {}; build both \
                     with the relabelling's k",
                    out.k(),
                    self.k
                ),
            ));
        }
        out.clear();
        let mut written = 0usize;
        self.run(
            buffer,
            transitions,
            candidates,
            stream,
            context,
            Output::AllPicks,
            |transition, choice| {
                // Close the transitions before this one (those without picks included).
                while written < transition {
                    out.end_transition();
                    written += 1;
                }
                out.push_copy(choice)
            },
        )?;
        while written < candidates.len() {
            out.end_transition();
            written += 1;
        }
        Ok(())
    }
}

/// A scorer's scores must be finite (a diverged network's are not).
fn check_scores(scores: &[f32]) -> Result<()> {
    match scores.iter().position(|score| !score.is_finite()) {
        None => Ok(()),
        Some(bad) => Err(Error::Message(format!(
            "the relabelling scorer returned {} for candidate pair {bad}; the networks have \
             diverged (lower learning_rate, keep max_grad_norm set)",
            scores[bad]
        ))),
    }
}

/// Index of the candidate not yet taken with the largest score; ties go to the earlier step.
/// At most `k` such scans per transition cost less than sorting its candidates.
fn best_left(scores: &[f32], taken: &[bool]) -> usize {
    let mut best = usize::MAX;
    for (index, (&score, &taken)) in scores.iter().zip(taken).enumerate() {
        if !taken && (best == usize::MAX || score > scores[best]) {
            best = index;
        }
    }
    assert!(
        best != usize::MAX,
        "a ranked pick with every candidate taken"
    );
    best
}

/// Index of the `n`-th (from 0) candidate not yet taken.
fn nth_left(taken: &[bool], n: usize) -> usize {
    taken
        .iter()
        .enumerate()
        .filter(|(_, taken)| !**taken)
        .nth(n)
        .map(|(index, _)| index)
        .expect("the stream drew below the number of candidates left")
}
