"""A population of Double DQN learners stepped as one batched JAX program.

P members that share one network shape (the seeds of a run, the variants of an experiment,
the cells of a sweep) keep their parameters stacked, ``[P, count]``, and take one gradient
step together: a ``jax.vmap`` of one member's update, compiled once per shape. igoal's Rust
side keeps the envs, the replay and the relabelling; it hands every member's sampled batch
across (as compact rows, encoded here, where the env's codec has an input layout) and reads
the TD errors back (``src/algo/population/``).

The arithmetic is igoal's faer learner's (``src/algo/dqn.rs``, ``src/nn/``), so one update
agrees with it up to float rounding:

- parameters: one flat float32 vector per member in igoal's ``Mlp`` layout, layer after
  layer, the weight ``[outputs, inputs]`` row-major, then the bias ``[outputs]``; ReLU after
  every hidden layer, the last layer linear;
- the dueling head: the last layer's row 0 is ``V``, rows ``1..=n`` the advantages,
  ``Q = V + A - mean(A)``; a separate value stream is the dueling network of doubled hidden
  widths whose weights off the blocks stay zero (``mask`` zeroes their gradients, as
  ``Mlp::backward`` does);
- Double DQN: one online forward over ``[s; s']`` (``inputs``, ``2B`` rows: the ``s`` rows,
  then the ``s'`` rows), the online argmax over the ``s'`` rows picks the next action, the
  target network values it, ``y = r + gamma (1 - terminated) Q_target(s', a*)``;
- the loss: Huber (delta 1) or squared error of the taken action's value, mean over the
  batch; the TD error reported is the mean of ``|y - Q(s, a)|``;
- gradient clipping to a global norm (``max_grad_norm``; ``inf`` disables it), scale
  ``max / (norm + 1e-6)`` when below 1, as PyTorch's ``clip_grad_norm_``;
- Adam as PyTorch computes it, the bias corrections given by the caller (computed in
  float64 from the step count, as the Rust Adam does): ``p -= step_size m / (sqrt(v)
  inv_root + eps)``.

Members differ in data and in the hyperparameters that are data (learning rate, gamma,
gradient bound); shapes, the head and the loss are static.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import partial

import numpy as np

# Same seeds, same result on the GPU too: XLA's deterministic GPU ops (scatter-free
# selections below keep them cheap). Read when JAX starts its backend, so it takes effect
# where this module is the first to use JAX in the process; the CPU is deterministic anyway.
_DETERMINISTIC = "--xla_gpu_deterministic_ops=true"
if _DETERMINISTIC not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_DETERMINISTIC}".strip()

import jax
import jax.numpy as jnp

HEADS = ("plain", "dueling")
VALUE_STREAMS = ("shared", "separate")
LOSSES = ("huber", "mse")


@dataclass(frozen=True)
class Shape:
    """A population's static shape: the stored layer sizes (for a dueling head the last
    is the number of Q-values; the stored last layer has one row more), the head, the
    value stream and the loss."""

    layer_sizes: tuple[int, ...]
    head: str = "plain"
    value_stream: str = "shared"
    loss: str = "huber"

    def __post_init__(self):
        sizes = tuple(int(size) for size in self.layer_sizes)
        object.__setattr__(self, "layer_sizes", sizes)
        if len(sizes) < 2 or min(sizes) < 1:
            raise ValueError(f"layer sizes {list(sizes)} need an input and an output, all >= 1")
        if self.head not in HEADS:
            raise ValueError(f"head {self.head!r} is not one of {HEADS}")
        if self.value_stream not in VALUE_STREAMS:
            raise ValueError(f"value stream {self.value_stream!r} is not one of {VALUE_STREAMS}")
        if self.value_stream == "separate" and (self.head != "dueling" or len(sizes) < 3):
            raise ValueError("a separate value stream needs a dueling head and a hidden layer")
        if self.value_stream == "separate" and any(size % 2 for size in sizes[1:-1]):
            raise ValueError(f"a separate value stream stores even hidden widths, not {list(sizes)}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss {self.loss!r} is not one of {LOSSES}")

    @property
    def num_actions(self) -> int:
        return self.layer_sizes[-1]

    @property
    def input_len(self) -> int:
        return self.layer_sizes[0]

    def stored(self) -> list[tuple[int, int]]:
        """``(outputs, inputs)`` of each stored layer."""
        sizes = list(self.layer_sizes)
        if self.head == "dueling":
            sizes[-1] += 1
        return [(sizes[i + 1], sizes[i]) for i in range(len(sizes) - 1)]

    @property
    def count(self) -> int:
        return sum(outputs * inputs + outputs for outputs, inputs in self.stored())

    def mask(self) -> np.ndarray:
        """1 where a parameter trains, 0 off a separate value stream's blocks."""
        mask = np.ones(self.count, dtype=np.float32)
        if self.value_stream != "separate":
            return mask
        offset = 0
        layers = self.stored()
        for index, (outputs, inputs) in enumerate(layers):
            weight = mask[offset : offset + outputs * inputs].reshape(outputs, inputs)
            if index > 0:
                half = inputs // 2
                for row in range(outputs):
                    value_unit = row == 0 if index == len(layers) - 1 else row >= outputs // 2
                    if value_unit:
                        weight[row, :half] = 0.0
                    else:
                        weight[row, half:] = 0.0
            offset += outputs * inputs + outputs
        return mask


@dataclass(frozen=True)
class Layout:
    """How compact ``[state | goal]`` rows encode (igoal's ``InputLayout``): element ``j``
    of a row is a one-hot block starting at input ``offsets[j]`` (value ``v`` sets input
    ``offsets[j] + v`` to 1) where ``one_hot[j]``, else the value itself at ``offsets[j]``;
    the first ``state_len`` elements are the state's, the rest the goal's; rows are
    ``width`` inputs wide. Blocks do not overlap, so :func:`encode` is exact: the codec's
    encoding bit for bit."""

    offsets: tuple[int, ...]
    one_hot: tuple[bool, ...]
    state_len: int
    width: int

    def __post_init__(self):
        object.__setattr__(self, "offsets", tuple(int(offset) for offset in self.offsets))
        object.__setattr__(self, "one_hot", tuple(bool(flag) for flag in self.one_hot))
        if len(self.offsets) != len(self.one_hot) or not 0 <= self.state_len <= len(self.offsets):
            raise ValueError(
                f"a layout of {len(self.offsets)} offsets, {len(self.one_hot)} one-hot flags and "
                f"state length {self.state_len}: one offset and one flag per element"
            )
        if any(offset < 0 or offset >= self.width for offset in self.offsets):
            raise ValueError(f"offsets {list(self.offsets)} must lie in 0..{self.width}")


def encode(layout: Layout, states, goals):
    """Compact rows ``[..., state_len]`` and ``[..., goal_len]`` (any dtype) as the float32
    inputs ``[..., width]`` the codec writes. Built from comparisons and one sum per input,
    no scatter (XLA's deterministic GPU mode serialises scatters)."""
    values = jnp.concatenate([states, goals], axis=-1).astype(jnp.float32)
    one_hot = jnp.asarray(layout.one_hot)
    position = jnp.asarray(layout.offsets, jnp.int32) + jnp.where(
        one_hot, values.astype(jnp.int32), 0
    )
    value = jnp.where(one_hot, 1.0, values)
    hit = position[..., :, None] == jnp.arange(layout.width, dtype=jnp.int32)
    return jnp.sum(jnp.where(hit, value[..., :, None], 0.0), axis=-2)


def _pair_inputs(layout: Layout, states, next_states, goals):
    """A batch's ``[s; s']`` inputs ``[2B, width]`` from its compact rows."""
    return jnp.concatenate(
        [encode(layout, states, goals), encode(layout, next_states, goals)], axis=0
    )


def _layers(shape: Shape, flat):
    offset = 0
    layers = []
    for outputs, inputs in shape.stored():
        weight = flat[offset : offset + outputs * inputs].reshape(outputs, inputs)
        offset += outputs * inputs
        bias = flat[offset : offset + outputs]
        offset += outputs
        layers.append((weight, bias))
    return layers


def q_values(shape: Shape, flat, inputs):
    """One member's Q-values ``[rows, num_actions]`` for ``inputs`` ``[rows, input_len]``."""
    x = inputs
    layers = _layers(shape, flat)
    for weight, bias in layers[:-1]:
        x = jax.nn.relu(x @ weight.T + bias)
    weight, bias = layers[-1]
    out = x @ weight.T + bias
    if shape.head == "dueling":
        value, advantage = out[:, :1], out[:, 1:]
        return value + advantage - advantage.mean(axis=1, keepdims=True)
    return out


def _loss(shape: Shape, flat, target_flat, inputs, actions, rewards, terminated, gamma):
    rows = actions.shape[0]
    q_both = q_values(shape, flat, inputs)
    q, q_next_online = q_both[:rows], jax.lax.stop_gradient(q_both[rows:])
    # Selections as one-hot products, not gathers: a gather's gradient is a scatter, which
    # XLA's deterministic GPU mode serialises.
    actions_taken = jax.nn.one_hot(actions, shape.num_actions, dtype=q.dtype)
    greedy = jax.nn.one_hot(jnp.argmax(q_next_online, axis=1), shape.num_actions, dtype=q.dtype)
    q_next = q_values(shape, target_flat, inputs[rows:])
    bootstrap = jnp.sum(q_next * greedy, axis=1)
    continuing = 1.0 - terminated.astype(jnp.float32)
    target = jax.lax.stop_gradient(rewards + gamma * continuing * bootstrap)
    predicted = jnp.sum(q * actions_taken, axis=1)
    residual = predicted - target
    if shape.loss == "huber":
        absolute = jnp.abs(residual)
        values = jnp.where(absolute < 1.0, 0.5 * residual * residual, absolute - 0.5)
    else:
        values = residual * residual
    return values.mean(), jnp.abs(target - predicted).mean()


def _member_update(shape: Shape, adam, mask, state, batch, hyper):
    flat, target_flat, first, second = state
    inputs, actions, rewards, terminated = batch
    gamma, max_norm, step_size, inv_root = hyper[0], hyper[1], hyper[2], hyper[3]
    beta1, beta2, epsilon = adam
    (loss, td), gradient = jax.value_and_grad(
        lambda p: _loss(shape, p, target_flat, inputs, actions, rewards, terminated, gamma),
        has_aux=True,
    )(flat)
    gradient = gradient * mask
    norm = jnp.sqrt(jnp.sum(gradient * gradient))
    scale = max_norm / (norm + 1e-6)
    gradient = jnp.where(scale < 1.0, gradient * scale, gradient)
    first = beta1 * first + (1.0 - beta1) * gradient
    second = beta2 * second + (1.0 - beta2) * gradient * gradient
    tiny = jnp.finfo(jnp.float32).tiny
    first = jnp.where(jnp.abs(first) < tiny, 0.0, first)
    second = jnp.where(jnp.abs(second) < tiny, 0.0, second)
    flat = flat - step_size * first / (jnp.sqrt(second) * inv_root + epsilon)
    # A non-finite loss shows as a NaN TD error, which the host checks on the values it
    # reads anyway (no second synchronisation).
    td = jnp.where(jnp.isfinite(loss), td, jnp.nan)
    return (flat, target_flat, first, second), td


@partial(jax.jit, static_argnums=(0, 1))
def _update(shape, adam, mask, state, batch, hyper, chosen):
    stepped, td = jax.vmap(partial(_member_update, shape, adam, mask))(state, batch, hyper)
    # Members not chosen keep their state, whatever their rows held.
    keep = chosen[:, None]
    state = tuple(jnp.where(keep, new, old) for new, old in zip(stepped, state))
    return state, td


@partial(jax.jit, static_argnums=(0, 1, 2))
def _update_many(shape, adam, layout, mask, state, batches, hypers, chosen, tau, polyak):
    """``K`` rounds of :func:`_update` as one ``lax.scan``, each round's Polyak average of
    the members where ``polyak`` is true inside it. The batches, hyperparameters and
    choices come member-major (``[P, K, ...]``: each member's rounds are one block on the
    host); with a ``layout`` the batches hold compact rows, encoded here round by round."""
    rounds_first = lambda array: jnp.swapaxes(array, 0, 1)
    batches, hypers, chosen = jax.tree_util.tree_map(rounds_first, (batches, hypers, chosen))

    def round_(state, xs):
        batch, hyper, chosen_now = xs
        if layout is not None:
            states, next_states, goals, *rest = batch
            inputs = jax.vmap(partial(_pair_inputs, layout))(states, next_states, goals)
            batch = (inputs, *rest)
        stepped, td = jax.vmap(partial(_member_update, shape, adam, mask))(state, batch, hyper)
        keep = chosen_now[:, None]
        online, target, first, second = (
            jnp.where(keep, new, old) for new, old in zip(stepped, state)
        )
        averaged = tau[:, None] * online + (1.0 - tau[:, None]) * target
        target = jnp.where((chosen_now & polyak)[:, None], averaged, target)
        return (online, target, first, second), td

    state, td = jax.lax.scan(round_, state, (batches, hypers, chosen))
    return state, rounds_first(td)


@jax.jit
def _polyak(online, target, tau, chosen):
    averaged = tau[:, None] * online + (1.0 - tau[:, None]) * target
    return jnp.where(chosen[:, None], averaged, target)


@jax.jit
def _copy_target(online, target, chosen):
    return jnp.where(chosen[:, None], online, target)


@partial(jax.jit, static_argnums=(0,))
def _act(shape, flat, inputs):
    q = jax.vmap(partial(q_values, shape))(flat, inputs)
    return jnp.argmax(q, axis=2).astype(jnp.int32)


@partial(jax.jit, static_argnums=(0,))
def _q(shape, flat, inputs):
    return jax.vmap(partial(q_values, shape))(flat, inputs)


def _device_batch(inputs, actions, rewards, terminated):
    """A batch's arrays as the compiled updates take them (``inputs`` already float32)."""
    return (
        inputs,
        jnp.asarray(actions, dtype=jnp.int32),
        jnp.asarray(rewards, dtype=jnp.float32),
        jnp.asarray(terminated, dtype=bool),
    )


def _diverged(members):
    """The error for members whose loss is not finite."""
    return FloatingPointError(
        f"training diverged: the loss of members {members.tolist()} is not finite; lower "
        "learning_rate or keep max_grad_norm set"
    )


class Population:
    """P Double DQN learners of one shape, their online and target parameters and Adam
    moments stacked on the default JAX device.

    ``parameters``: ``[P, count]`` float32 in igoal's layout (the target starts equal);
    ``adam``: ``(beta1, beta2, epsilon)``, shared by all members; ``layout``: a
    :class:`Layout` when :meth:`update_many` takes compact rows (``None``: encoded inputs).
    """

    def __init__(self, shape: Shape, parameters, adam=(0.9, 0.999, 1e-8), layout=None):
        parameters = np.asarray(parameters, dtype=np.float32)
        if parameters.ndim != 2 or parameters.shape[1] != shape.count:
            raise ValueError(
                f"parameters of shape {parameters.shape} do not fit {shape}: expected "
                f"[members, {shape.count}]"
            )
        if layout is not None and layout.width != shape.input_len:
            raise ValueError(f"{layout} encodes rows of {layout.width} inputs, {shape} takes "
                             f"{shape.input_len}")
        self.shape = shape
        self.layout = layout
        self.members = parameters.shape[0]
        self.adam = tuple(float(value) for value in adam)
        self.mask = jnp.asarray(shape.mask())
        online = jnp.asarray(parameters)
        zeros = jnp.zeros_like(online)
        self.state = (online, online, zeros, zeros)
        self.steps = np.zeros(self.members, dtype=np.int64)

    def load(self, target, first_moment, second_moment, steps):
        """Sets every member's target parameters, Adam moments (each ``[P, count]``) and
        Adam step counts ``[P]`` (a resumed or already trained learner's)."""
        arrays = []
        for name, values in (("target", target), ("first_moment", first_moment),
                             ("second_moment", second_moment)):
            values = np.asarray(values, dtype=np.float32)
            if values.shape != (self.members, self.shape.count):
                raise ValueError(
                    f"{name} of shape {values.shape}: expected {(self.members, self.shape.count)}"
                )
            arrays.append(jnp.asarray(values))
        steps = np.asarray(steps, dtype=np.int64)
        if steps.shape != (self.members,) or np.any(steps < 0):
            raise ValueError(f"steps {steps}: expected {self.members} counts >= 0")
        self.state = (self.state[0], *arrays)
        self.steps = steps.copy()

    def _chosen(self, members):
        """``members`` as ``[P]`` bools (all true for ``None``)."""
        if members is None:
            return np.ones(self.members, dtype=bool)
        chosen = np.asarray(members, dtype=bool)
        if chosen.shape != (self.members,):
            raise ValueError(f"members {chosen}: expected {self.members} bools")
        return chosen

    def _members(self, name, values, dtype):
        values = np.broadcast_to(np.asarray(values, dtype=dtype), (self.members,))
        if not np.all(np.isfinite(values) | np.isposinf(values)):
            raise ValueError(f"{name} must be finite (or inf for no bound), got {values}")
        return values

    def update(self, inputs, actions, rewards, terminated, learning_rate, gamma, max_grad_norm,
               members=None):
        """One gradient step of every member on its own batch: ``inputs`` ``[P, 2B,
        input_len]`` (the ``s`` rows then the ``s'`` rows, goal appended, encoded),
        ``actions`` ``[P, B]``, ``rewards`` ``[P, B]``, ``terminated`` ``[P, B]``;
        ``learning_rate``, ``gamma``, ``max_grad_norm`` one per member or one for all
        (``inf``: no clipping). With ``members`` (``[P]`` bools) only the members where it
        is true step; the others keep their state and step count, whatever their rows.
        Returns the mean absolute TD errors ``[P]`` (numpy; the others' are meaningless)."""
        inputs = jnp.asarray(inputs, dtype=jnp.float32)
        p, rows2, width = inputs.shape
        if p != self.members or width != self.shape.input_len or rows2 % 2:
            raise ValueError(
                f"inputs of shape {inputs.shape}: expected [{self.members}, 2 x batch, "
                f"{self.shape.input_len}]"
            )
        chosen = self._chosen(members)
        steps = self.steps + chosen.astype(np.int64)
        beta1, beta2, epsilon = self.adam
        lr = np.broadcast_to(np.asarray(learning_rate, dtype=np.float64), (self.members,))
        # A member that does not step (and has never stepped) gets step 1's corrections,
        # which its discarded update ignores, rather than a division by zero.
        corrected = np.maximum(steps, 1).astype(np.float64)
        step_size = (lr / (1.0 - beta1 ** corrected)).astype(np.float32)
        inv_root = (1.0 / np.sqrt(1.0 - beta2 ** corrected)).astype(np.float32)
        # One [P, 4] array: one transfer for every per-member number.
        hyper = np.stack(
            [
                self._members("gamma", gamma, np.float32),
                self._members("max_grad_norm", max_grad_norm, np.float32),
                step_size,
                inv_root,
            ],
            axis=1,
        )
        batch = _device_batch(inputs, actions, rewards, terminated)
        state, td = _update(
            self.shape,
            (np.float32(beta1), np.float32(beta2), np.float32(epsilon)),
            self.mask,
            self.state,
            batch,
            hyper,
            chosen,
        )
        td = np.asarray(td)
        if not np.all(np.isfinite(td[chosen])):
            raise _diverged(np.flatnonzero(~np.isfinite(td) & chosen))
        self.state = state
        self.steps = steps
        return td

    def update_many(self, rows, actions, rewards, terminated, chosen, learning_rate, gamma,
                    max_grad_norm, tau, polyak, act_inputs=None):
        """``K`` rounds of :meth:`update` in one compiled program, every array member-major
        (member ``m``'s round ``k`` at index ``[m, k]``). ``rows``: without a layout, the
        encoded inputs ``[P, K, 2B, input_len]``; with one (see :class:`Layout`), the
        compact rows ``(states, next_states, goals)``, ``[P, K, B, state_len]`` twice and
        ``[P, K, B, goal_len]``, encoded on the device. ``actions``, ``rewards``,
        ``terminated`` ``[P, K, B]``, ``chosen`` ``[P, K]`` bools (the members that step in
        each round); after each round the members where ``polyak`` (``[P]`` bools) is true
        and that stepped average their target with ``tau`` (``[P]``). With ``act_inputs``
        (``[P, rows, input_len]``) also the greedy actions of the updated networks, by the
        program :meth:`act` runs (the same bits as a call of its own): the next lockstep
        step's actions in the same round trip. Returns the TD errors ``[P, K]`` and the
        actions ``[P, rows]`` (int32) or ``None``."""
        if self.layout is None:
            rows = (jnp.asarray(rows, dtype=jnp.float32),)
            p, rounds, rows2, width = rows[0].shape
            if p != self.members or width != self.shape.input_len or rows2 % 2:
                raise ValueError(
                    f"inputs of shape {rows[0].shape}: expected [{self.members}, rounds, 2 x "
                    f"batch, {self.shape.input_len}]"
                )
        else:
            rows = tuple(jnp.asarray(part) for part in rows)
            goal_len = len(self.layout.offsets) - self.layout.state_len
            lens = (self.layout.state_len, self.layout.state_len, goal_len)
            shapes = [part.shape for part in rows]
            if len(rows) != 3 or any(
                len(shape) != 4 or shape[:3] != shapes[0][:3] or shape[3] != length
                for shape, length in zip(shapes, lens)
            ) or shapes[0][0] != self.members:
                raise ValueError(
                    f"compact rows of shapes {shapes}: expected states, next states and goals "
                    f"[{self.members}, rounds, batch, n] with n = {lens}"
                )
            p, rounds = shapes[0][:2]
        chosen = np.asarray(chosen, dtype=bool)
        if chosen.shape != (self.members, rounds):
            raise ValueError(f"chosen of shape {chosen.shape}: expected {(self.members, rounds)}")
        beta1, beta2, epsilon = self.adam
        per_member = lambda name, values: self._members(name, values, np.float32)[:, None]
        lr = np.broadcast_to(np.asarray(learning_rate, dtype=np.float64), (self.members,))
        # Each round's step counts, and Adam's bias corrections from them in float64.
        steps = self.steps[:, None] + np.cumsum(chosen, axis=1, dtype=np.int64)
        corrected = np.maximum(steps, 1).astype(np.float64)
        hypers = np.stack(
            [
                np.broadcast_to(per_member("gamma", gamma), steps.shape),
                np.broadcast_to(per_member("max_grad_norm", max_grad_norm), steps.shape),
                (lr[:, None] / (1.0 - beta1 ** corrected)).astype(np.float32),
                (1.0 / np.sqrt(1.0 - beta2 ** corrected)).astype(np.float32),
            ],
            axis=2,
        ).astype(np.float32)
        batches = (*rows[:-1], *_device_batch(rows[-1], actions, rewards, terminated))
        state, td = _update_many(
            self.shape,
            (np.float32(beta1), np.float32(beta2), np.float32(epsilon)),
            self.layout,
            self.mask,
            self.state,
            batches,
            hypers,
            chosen,
            self._members("tau", tau, np.float32),
            np.broadcast_to(np.asarray(polyak, dtype=bool), (self.members,)),
        )
        td = np.asarray(td)
        if not np.all(np.isfinite(td[chosen])):
            raise _diverged(np.flatnonzero(np.any(~np.isfinite(td) & chosen, axis=1)))
        self.state = state
        self.steps = steps[:, -1].copy() if rounds else self.steps
        return td, (None if act_inputs is None else self.act(act_inputs))

    def sync_target(self, members=None):
        """Copies the online parameters to the target of every member (or of the members
        where ``members`` is true)."""
        online, target, first, second = self.state
        if members is None:
            target = online
        else:
            target = _copy_target(online, target, self._chosen(members))
        self.state = (online, target, first, second)

    def polyak(self, tau, members=None):
        """``target = tau online + (1 - tau) target``, ``tau`` one per member or one (of
        every member, or of the members where ``members`` is true)."""
        online, target, first, second = self.state
        tau = self._members("tau", tau, np.float32)
        chosen = self._chosen(members)
        self.state = (online, _polyak(online, target, tau, chosen), first, second)

    def act(self, inputs):
        """Greedy actions ``[P, rows]`` (int32) for ``inputs`` ``[P, rows, input_len]``."""
        return np.asarray(_act(self.shape, self.state[0], jnp.asarray(inputs, jnp.float32)))

    def q_values(self, inputs):
        """Online Q-values ``[P, rows, num_actions]``."""
        return np.asarray(_q(self.shape, self.state[0], jnp.asarray(inputs, jnp.float32)))

    def parameters(self):
        """Online parameters, target parameters, Adam's first and second moments (each
        ``[P, count]`` numpy float32) and the step counts ``[P]``."""
        online, target, first, second = (np.asarray(array) for array in self.state)
        return online, target, first, second, self.steps.copy()

    def score_pairs(self, inputs, next_inputs, transition, actions, rewards, terminated, gamma,
                    observation_len):
        """EHER's scores: the TD error of every (transition, candidate goal) pair of every
        member under its **online** network, as igoal's faer scorer computes it
        (``QAgent::td_errors``): ``|r + gamma (1 - terminated) max_a' Q(s', g, a') - Q(s, g,
        a)|``, no target network and no Double DQN action (Algorithm 1 of the paper).

        ``inputs`` ``[P, N, input_len]``: one ``[s | g]`` row per pair; ``next_inputs`` ``[P,
        T, input_len]``: one ``[s' | g]`` row per transition with pairs, whose observation
        part (the first ``observation_len`` columns) every pair of that transition shares
        (its goal part is the pair's own); ``transition`` ``[P, N]``: each pair's row of
        ``next_inputs``; ``actions``, ``rewards``, ``terminated`` ``[P, N]``: the action of
        each pair's transition, the reward and terminal flag under its goal; ``gamma`` one
        per member or one. Members' pair lists are padded to ``N`` with zero rows (any
        ``transition`` in range), whose scores are meaningless. Returns ``[P, N]`` float32
        (numpy), by one compiled program for all members."""
        inputs = jnp.asarray(inputs, dtype=jnp.float32)
        next_inputs = jnp.asarray(next_inputs, dtype=jnp.float32)
        p, pairs, width = inputs.shape
        observation_len = int(observation_len)
        if (p != self.members or width != self.shape.input_len
                or next_inputs.shape[0] != p or next_inputs.shape[2] != width
                or not 0 <= observation_len <= width):
            raise ValueError(
                f"pair inputs of shape {inputs.shape} and next inputs of shape "
                f"{next_inputs.shape} (observation {observation_len} wide): expected "
                f"[{self.members}, pairs, {width}] and [{self.members}, transitions, {width}]"
            )
        transition = np.asarray(transition, dtype=np.int32)
        if transition.shape != (p, pairs) or (
            pairs and (transition.min() < 0 or transition.max() >= next_inputs.shape[1])
        ):
            raise ValueError(
                f"pair transitions of shape {transition.shape}: expected {(p, pairs)}, each a "
                f"row of the {next_inputs.shape[1]} next inputs"
            )
        scores = _score_pairs(
            self.shape,
            observation_len,
            self.state[0],
            inputs,
            next_inputs,
            jnp.asarray(transition),
            *_device_batch(inputs, actions, rewards, terminated)[1:],
            jnp.asarray(self._members("gamma", gamma, np.float32)),
        )
        return np.asarray(scores)


def _member_scores(shape, observation_len, flat, inputs, next_inputs, transition, actions,
                   rewards, terminated, gamma):
    """One member's pair scores (see :meth:`Population.score_pairs`)."""
    # Each pair's [s' | g]: its transition's s' (a gather: no gradient, so no scatter)
    # and its own goal.
    columns = jnp.arange(inputs.shape[1]) < observation_len
    next_rows = jnp.where(columns[None, :], next_inputs[transition], inputs)
    q = q_values(shape, flat, jnp.concatenate([inputs, next_rows], axis=0))
    pairs = inputs.shape[0]
    q_now, q_next = q[:pairs], q[pairs:]
    taken = jnp.sum(q_now * jax.nn.one_hot(actions, shape.num_actions, dtype=q.dtype), axis=1)
    bootstrap = jnp.where(terminated, 0.0, gamma * jnp.max(q_next, axis=1))
    return jnp.abs(rewards + bootstrap - taken)


@partial(jax.jit, static_argnums=(0, 1))
def _score_pairs(shape, observation_len, flat, inputs, next_inputs, transition, actions,
                 rewards, terminated, gamma):
    return jax.vmap(partial(_member_scores, shape, observation_len))(
        flat, inputs, next_inputs, transition, actions, rewards, terminated, gamma
    )
