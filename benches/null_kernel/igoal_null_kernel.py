"""A kernel that does no physics: step() returns its in-place outputs at once. The
physics_bridge benchmark drives it from Rust and from a Python loop to measure what the
bridge itself costs per lockstep step, free of the physics' noise."""

NQ = NV = 12


class NullKernel:
    nq = NQ
    nv = NV
    substeps = 10
    dv = 0.2
    num_actions = 9

    def __init__(self, num_envs, **options):
        self.num_envs = num_envs

    def step(self, qpos, qvel, agent_action, adversary_action=None, out_qpos=None, out_qvel=None):
        return out_qpos, out_qvel

    def move(self, qpos, qvel, action, out_qpos=None, out_qvel=None):
        return out_qpos, out_qvel


def make_kernel(backend, num_envs, **options):
    return NullKernel(num_envs, **options)
