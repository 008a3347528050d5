"""Cost of one learning update and of one acting forward pass.

An update is what training does 1000 times after each episode: sample 128 transitions from
a full replay of 1e6 three-pursuer transitions (width 9), forward and backward through the
online and target networks, an Adam step, and the priority update. Acting is one forward
pass for the 3 pursuers, through torch and through the numpy copy of the weights.

It also plays evaluation episodes (training arena, 3 pursuers) with the shipped policy's
network acting for all pursuers in one batched pass, and prints environment steps per
second, also with the safety shield (dacoop.control.shield) checking every action, and with the
endgame planner (dacoop.control.endgame) as well, and the cost of one sweep of the planner's
distance field. The episodes are those an evaluation plays: untrained weights would
collide within a few dozen steps, and time resets more than steps.

    python benchmarks/learner_speed.py [--updates 2000] [--threads 1] [--eval-steps 20000] [--no-compile]

The learner is compiled, as `dacoop train` compiles it, unless --no-compile; the line
`compile_s` gives the time its first update took to compile.

`matrix_products_us` times the update's matrix products alone: what no rewrite of the
update on this CPU in float32 can go below. The last line is `ms_per_update X`, X the fastest of 10 blocks of updates (the line before
it gives their mean).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from dacoop.control.endgame import EndgameParams
from dacoop.control.policy import Policy, PolicyMetadata, QNetwork, load_policy
from dacoop.control.shield import ShieldParams
from dacoop.learning.learner import D3QNLearner
from dacoop.learning.replay import PrioritizedReplay
from dacoop.sim.observation import N_LOCAL, observation_size

BATCH = 128
CAPACITY = 1_000_000
N_PURSUERS = 3


def full_replay(rng: np.random.Generator) -> PrioritizedReplay:
    width = observation_size(N_PURSUERS)
    replay = PrioritizedReplay(width, CAPACITY)
    replay.add_batch(
        rng.random((CAPACITY, width), dtype=np.float32),
        rng.integers(0, 24, CAPACITY),
        rng.random(CAPACITY, dtype=np.float32),
        rng.random((CAPACITY, width), dtype=np.float32),
        rng.random(CAPACITY) < 0.01,
    )
    # Spread-out priorities, as after some training, rather than all equal.
    replay.update_priorities(np.arange(CAPACITY), rng.exponential(size=CAPACITY))
    return replay


def update_products() -> list[tuple[int, int, int]]:
    """(m, k, n) of every matrix product in one update, walking the network's parts as the
    learner does: the online network over s and s' (2B rows), the target network over s'
    (B rows), and the backward pass over s (B rows)."""
    parts = QNetwork().parts()
    slots = N_PURSUERS - 1
    # (rows per batch row, in, out) of each product the forward pass makes; the heads' first
    # layers run as one.
    first_advantage, first_value = parts.advantage[0], parts.value[0]
    layers = [(slots, layer.in_features, layer.out_features) for layer in parts.teammate]
    layers += [(1, layer.in_features, layer.out_features) for layer in parts.trunk]
    layers.append((1, first_advantage.in_features, first_advantage.out_features + first_value.out_features))
    layers += [(1, layer.in_features, layer.out_features) for layer in parts.advantage[1:] + parts.value[1:]]
    forward = [(rows * per_row, k, n) for rows in (2 * BATCH, BATCH) for per_row, k, n in layers]
    weight_grads = [(n, BATCH * per_row, k) for per_row, k, n in layers]
    # Every layer passes its gradient on to its input but the first teammate layer, and the
    # trunk's first layer only to its teammate features.
    input_grads = [(BATCH * per_row, n, k) for per_row, k, n in layers]
    del input_grads[0]
    trunk_first = len(parts.teammate) - 1
    per_row, n, k = input_grads[trunk_first]
    input_grads[trunk_first] = (per_row, n, k - N_LOCAL)
    return forward + weight_grads + input_grads


def products_us() -> float:
    """The update's matrix products alone, on random float32 matrices: a floor under any
    update written for this network on this CPU."""
    pairs = [(torch.randn(m, k), torch.randn(k, n)) for m, k, n in update_products()]
    return microseconds(lambda: [torch.mm(a, b) for a, b in pairs], 500)


def microseconds(fn, repeats: int) -> float:
    """Best of five timings of repeats calls, in microseconds per call."""
    best = float("inf")
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, time.perf_counter() - start)
    return best / repeats * 1e6


def eval_steps_per_s(policy: Policy, steps: int, shield=None, endgame=None) -> float:
    """Evaluation-mode steps per second with the policy acting, through the shield if one
    (dacoop.control.shield.ShieldParams) is given, and with the endgame planner if its parameters
    (dacoop.control.endgame.EndgameParams) are."""
    from dacoop import PursuitEnv
    from dacoop.control.evaluate import episode_seed
    from dacoop.control.policy import PolicyController

    env, controller = PursuitEnv("training", N_PURSUERS, mode="eval"), PolicyController(policy, shield, endgame)
    obs, _ = env.reset(seed=episode_seed(0, 0))
    episodes = 1
    start = time.perf_counter()
    for _ in range(steps):
        obs, _, terminated, truncated, _ = controller.step(env, obs)
        if terminated or truncated:
            obs, _ = env.reset(seed=episode_seed(0, episodes))
            episodes += 1
    return steps / (time.perf_counter() - start)


def endgame_sweep_us() -> float:
    """One sweep of the endgame planner's distance field over the training arena's 2 cm grid
    (180 x 250 cells), from one goal cell: each sweep does the same array work."""
    from dacoop.control.endgame import Wave

    cell_m = EndgameParams().cell_m
    free = np.ones((round(5.0 / cell_m), round(3.6 / cell_m)), dtype=bool)
    goals = np.zeros_like(free)
    goals[-1, free.shape[1] // 2] = True
    return microseconds(lambda: Wave(free, goals, cell_m).spread(20), 10) / 20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=2000, help="timed updates")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--eval-steps", type=int, default=20000, help="evaluation steps with the network acting")
    parser.add_argument("--no-compile", action="store_true", help="time the uncompiled learner")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as training does
    torch.manual_seed(0)
    rng = np.random.default_rng(0)

    replay = full_replay(rng)
    learner = D3QNLearner(compile=not args.no_compile)
    obs3 = replay.obs[:N_PURSUERS].copy()
    metadata = PolicyMetadata.create("dacoop", "bench", N_PURSUERS, "bench", 0)
    for backend in ("torch", "numpy"):
        policy = Policy(learner.online, metadata, backend)
        print(f"act_us_{backend} {microseconds(lambda: policy.act(obs3), 2000):.1f}")

    shipped = load_policy("default")
    print(f"eval_steps_per_s {eval_steps_per_s(shipped, args.eval_steps):.0f}")
    print(f"eval_steps_per_s_shield {eval_steps_per_s(shipped, args.eval_steps // 4, ShieldParams()):.0f}")
    planned = eval_steps_per_s(shipped, args.eval_steps // 4, ShieldParams(), EndgameParams())
    print(f"eval_steps_per_s_endgame {planned:.0f}")
    print(f"endgame_sweep_us {endgame_sweep_us():.1f}  (one sweep of the distance field, training arena grid)")

    indices, batch, weights = replay.sample(BATCH, 0.4, rng)
    start = time.perf_counter()
    td, _ = learner.update(batch, weights)
    if not args.no_compile:
        print(f"compile_s {time.perf_counter() - start:.1f}")
    print(f"sample_us {microseconds(lambda: replay.sample(BATCH, 0.4, rng), 500):.1f}")
    print(f"learner_update_us {microseconds(lambda: learner.update(batch, weights), 200):.1f}")
    flops = sum(2 * m * k * n for m, k, n in update_products())
    floor = products_us()
    print(f"matrix_products_us {floor:.1f}  ({flops / 1e6:.1f} MFLOP, {flops / floor / 1e3:.0f} GFLOP/s)")
    print(f"priority_update_us {microseconds(lambda: replay.update_priorities(indices, td), 500):.1f}")

    def one_update() -> None:
        indices, batch, weights = replay.sample(BATCH, 0.4, rng)
        td, _ = learner.update(batch, weights)
        replay.update_priorities(indices, td)

    for _ in range(100):  # warm-up
        one_update()
    # Blocks of updates: on a shared machine the fastest block is the cost of the code,
    # the mean also pays for whoever else is running.
    blocks = []
    for _ in range(10):
        start = time.perf_counter()
        for _ in range(args.updates // 10):
            one_update()
        blocks.append((time.perf_counter() - start) / (args.updates // 10) * 1e3)
    print(f"threads {torch.get_num_threads()}, {args.updates} full updates in 10 blocks")
    print(f"ms_per_update_mean {np.mean(blocks):.3f}")
    print(f"ms_per_update {min(blocks):.3f}")

if __name__ == "__main__":
    main()
