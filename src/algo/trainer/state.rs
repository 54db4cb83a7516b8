//! A trainer's checkpoint: [`Trainer::save_state`] writes what training has changed, and
//! [`Trainer::restore_state`] reads it back and checks it before anything uses it.

use super::*;

impl<B: BatchEnv> Trainer<B> {
    /// Saves everything training has changed since [`new`](Self::new) into a checkpoint:
    /// counters, stream positions, networks and optimiser moments, the relabelling's state,
    /// the replay and its staged episodes, the training envs mid-episode and the
    /// evaluations so far. Call it between steps, after any due evaluation.
    pub fn save_state(&self, out: &mut Encoder) -> Result<()> {
        out.section("trainer");
        for value in [
            self.steps,
            self.episodes,
            self.updates,
            self.pending,
            self.next_target_copy,
            self.next_eval,
            self.td_count,
            self.explore.counter(),
            self.replay_stream.counter(),
        ] {
            out.u64(value);
        }
        out.value(self.td_sum);
        out.value(self.started.elapsed().as_secs_f64());
        out.u64(self.evals.len() as u64);
        for point in &self.evals {
            out.u64(point.step);
            for value in point.metrics() {
                out.value(value);
            }
        }
        self.agent.save_state(out);
        out.slice(self.evaluated.parameters());
        self.relabelling.save_state(out);
        self.writer.save_state(out);
        self.buffer.save_state(out);
        if let Some(stored) = &self.stored {
            stored.save_state(out);
        }
        self.env.save_state(out)?;
        // The evaluation envs restart from the test seed at every evaluation; only an
        // installed test adversary's draws carry over.
        self.eval_env.save_state(out)
    }

    /// Restores what [`save_state`](Self::save_state) saved onto a trainer built by
    /// [`new`](Self::new) from the same config and envs.
    pub fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("trainer")?;
        let mut counters = [0u64; 9];
        for (counter, what) in counters.iter_mut().zip([
            "env steps",
            "episodes",
            "gradient steps",
            "pending env steps",
            "next target copy",
            "next evaluation",
            "TD count",
            "exploration stream",
            "replay stream",
        ]) {
            *counter = input.u64(what)?;
        }
        let [
            steps,
            episodes,
            updates,
            pending,
            next_target_copy,
            next_eval,
            td_count,
            explore,
            replay,
        ] = counters;
        // What stepping keeps true of the counters, checked before any is used: a damaged
        // `pending` would run that many gradient steps, a damaged `steps` would misalign
        // every schedule.
        let dqn = &self.config.dqn;
        let num_envs = self.env.num_envs() as u64;
        let interval = dqn.target_update_interval;
        let counter_problem = if steps % num_envs.max(1) != 0 {
            Some(format!(
                "{steps} env steps are not a multiple of the {num_envs} lockstep envs"
            ))
        } else if episodes > steps {
            Some(format!("{episodes} episodes in {steps} env steps"))
        } else if pending >= dqn.train_freq {
            Some(format!(
                "{pending} env steps pending a gradient step, with train_freq = {}",
                dqn.train_freq
            ))
        } else if td_count > updates {
            Some(format!(
                "{td_count} TD errors summed over {updates} gradient steps"
            ))
        } else if interval > 0
            && (next_target_copy % interval != 0
                || next_target_copy < interval
                || next_target_copy > steps.saturating_add(interval))
        {
            Some(format!(
                "the next target copy is due at env step {next_target_copy}, not a multiple \
                 of target_update_interval = {interval} within one interval of {steps}"
            ))
        } else {
            None
        };
        if let Some(problem) = counter_problem {
            return Err(Error::Message(format!("the trainer's counters: {problem}")));
        }
        self.steps = steps;
        self.episodes = episodes;
        self.updates = updates;
        self.pending = pending;
        self.next_target_copy = next_target_copy;
        self.next_eval = next_eval;
        self.td_count = td_count;
        self.explore.set_counter(explore);
        self.replay_stream.set_counter(replay);
        self.td_sum = input.value("TD sum")?;
        // Training time before the checkpoint counts in the resumed run's timings.
        let seconds: f64 = input.value("training seconds")?;
        let before = Duration::try_from_secs_f64(seconds).unwrap_or_default();
        self.started = Instant::now()
            .checked_sub(before)
            .unwrap_or_else(Instant::now);
        let count = input.u64("evaluations")?;
        self.evals.clear();
        for _ in 0..count {
            let step = input.u64("evaluation step")?;
            let mut values = [0f64; 6];
            for value in &mut values {
                *value = input.value("evaluation metric")?;
            }
            let previous = self.evals.last().map_or(0, |point| point.step);
            if step < previous || step > steps {
                return Err(Error::Message(format!(
                    "evaluation {} is at env step {step}, after the evaluation at {previous} \
                     and within the {steps} env steps trained",
                    self.evals.len()
                )));
            }
            self.evals.push(EvalPoint::from_metrics(step, values));
        }
        // Every interval evaluation advances the next one by the interval.
        let interval = self.config.eval.interval;
        let expected = (count.checked_add(1)).and_then(|due| due.checked_mul(interval));
        if expected != Some(next_eval) {
            return Err(Error::Message(format!(
                "the next evaluation is due at env step {next_eval} after {count} evaluations \
                 every {interval} env steps"
            )));
        }
        self.agent.restore_state(input)?;
        let adam_steps = self.agent.adam().steps_taken();
        if adam_steps > updates {
            return Err(Error::Message(format!(
                "the optimiser took {adam_steps} steps in {updates} gradient steps"
            )));
        }
        input.fill("evaluated network", self.evaluated.parameters_mut())?;
        self.relabelling.restore_state(input)?;
        let num_actions = self.env.spec().num_actions;
        self.writer
            .restore_state(input, self.buffer.codec(), num_actions)?;
        self.buffer.restore_state(input)?;
        if let Some(stored) = &mut self.stored {
            stored.restore_state(input, &self.buffer)?;
        }
        self.env.restore_state(input)?;
        self.eval_env.restore_state(input)
    }
}
