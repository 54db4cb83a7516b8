"""The arithmetic of the Double DQN updates of an `igoal reproduce --out DIR` folder.

Usage: python3 benches/update_flops.py DIR

Per run folder: its gradient steps (summary.json) times the flops of one update of batch 64
(online forward of [s; s'], target forward of s', the weight gradients, the input gradients
past the first layer; 2 flops per multiply-add), the layer shapes read from its snapshot's
safetensors header. The difficulty map writes no run folders: its cells are computed from
its config (HER, [64, 64], 2 actions, 5 seeds x 29000 updates). Acting, evaluation, EHER's
ranking and RND are not counted, so this is a lower bound on the work."""
import json, struct, sys, pathlib

root = pathlib.Path(sys.argv[1])
BATCH = 64

def layer_macs(shapes):
    macs = [o * i for o, i in shapes]
    return sum(macs), sum(macs[1:])

def shapes_of(snapshot):
    with open(snapshot, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
    layers = sorted((k for k in header if k.endswith(".weight")), key=lambda k: int(k.split(".")[1]))
    return [tuple(header[k]["shape"]) for k in layers]

def update_flops(s, rest):
    """Online forward over [s; s'] (2B rows), target forward over s' (B), dW (B), dX past
    layer 1 (B), from the multiply-adds per row `s` (all layers) and `rest` (past the first)."""
    return 2 * BATCH * (2 * s + s + s + rest)

total_update = total_act = 0.0
rows = []
for summary in sorted(root.rglob("summary.json")):
    data = json.loads(summary.read_text())
    if "gradient_steps" not in data:
        continue
    snaps = [summary.parent / p for p in data.get("snapshots", []) if "step-" not in str(p)]
    if not snaps:
        continue
    s, rest = layer_macs(shapes_of(snaps[0]))
    grads = sum(data["gradient_steps"])
    u = grads * update_flops(s, rest)
    total_update += u
    rows.append((str(summary.parent.relative_to(root)), grads, s, u / 1e12))

# The difficulty map: HER, [64, 64], 2 actions, 5 seeds x (30000 - 1000) updates per cell.
map_flops = 0.0
if (root / "difficulty-map" / "difficulty.csv").exists():
    for n in range(3, 10):
        for r in range(1, 10):
            width = 2 * n * (r + 1) + 2 * n
            s, rest = layer_macs([(64, width), (64, 64), (2, 64)])
            map_flops += 5 * 29000 * update_flops(s, rest)
    rows.append(("difficulty-map (63 cells, computed)", 63 * 5 * 29000, None, map_flops / 1e12))
for name, grads, s, tf in rows:
    print(f"{name:60s} {grads:>10} updates {tf:8.2f} TFLOP")
tot = (total_update + map_flops) / 1e12
print(f"total {tot:.2f} TFLOP of Double DQN updates (acting, evaluation, EHER ranking and RND not counted)")
# The rate faer's GEMM reached on these shapes in a profile of training on this machine.
gflops = 88.0
print(f"at {gflops:.0f} GFLOP/s per core on 2 cores: {tot * 1e12 / (2 * gflops * 1e9) / 60:.1f} min")
