"""ERA simulator benchmark (prints figures; no timing asserts).

    PYTHONPATH=src/era_sim:src/era_controller .venv/bin/python benchmarks/bench_sim.py

Reports: single env step time; batched model control-steps/s (and the vector
env with autoreset) for B = 1024, 4096 at n = 5, 10; greedy decision time at
n = 10, 16; and, in the same run, the plain per-arm Python loop over the same
equations (``reference_step``) with the speed-up ratio.
"""
import time

import numpy as np

from era_sim.env import ERAEnv, ERAVectorEnv
from era_sim.model import ERAModel, reference_step
from era_sim.params import load_params
from era_sim.plant import Plant
from era_controller.policies import load_policy


def timeit(fn, min_time=0.5, min_reps=3):
    fn()
    reps, t0 = 0, time.perf_counter()
    while True:
        fn()
        reps += 1
        el = time.perf_counter() - t0
        if el >= min_time and reps >= min_reps:
            return el / reps


def states(p, B, rng):
    theta = rng.uniform(0.4 * p.angle_min, 0.4 * p.angle_max, B)
    return (-p.r[None, :] * theta[:, None], theta, rng.uniform(-0.1, 0.1, B),
            rng.uniform(0.8 * p.angle_min, 0.8 * p.angle_max, B))


def main():
    rng = np.random.default_rng(0)
    print("== single env (ERAEnv.step, n=5)")
    env = ERAEnv(n=5)
    env.reset(seed=0)

    def one():
        _, _, t, tr, _ = env.step(int(rng.integers(32)))
        if t or tr:
            env.reset()
    t = timeit(one)
    print(f"  ERAEnv.step: {t * 1e6:8.1f} us/step  ({1 / t:,.0f} steps/s)")

    print("== batched control steps (ERAModel.step, random actions) vs per-arm Python loop")
    for n in (5, 10):
        p = load_params(n)
        m = ERAModel(p)
        x, th, om, g = states(p, 4096, rng)
        ref_arms = 200
        a_all = rng.integers(0, 1 << n, 4096)
        t_ref = timeit(lambda: [reference_step(p, x[j], th[j], om[j], g[j], int(a_all[j]))
                                for j in range(ref_arms)]) / ref_arms
        for B in (1024, 4096):
            a = a_all[:B]
            t = timeit(lambda: m.step(x[:B], th[:B], om[:B], g[:B], a))
            rate = B / t
            print(f"  n={n:2d} B={B:5d}: {rate / 1e6:6.2f} M control-steps/s ({t * 1e3:.3f} ms/batch)"
                  f" | reference_step loop: {1 / t_ref:,.0f} steps/s | ratio x{rate * t_ref:,.0f}")
        venv = ERAVectorEnv(num_envs=4096, n=n)
        venv.reset(seed=0)
        acts = rng.integers(0, 1 << n, (8, 4096))
        k = [0]

        def vstep():
            venv.step(acts[k[0] % 8])
            k[0] += 1
        t = timeit(vstep)
        print(f"  n={n:2d} ERAVectorEnv B=4096 (autoreset, random actions): {4096 / t / 1e6:6.2f} M env-steps/s")
        # the tracking task on the plant with losses, motor and load, in the same run:
        # its per-step cost against the goal task's vector env (the same-run baseline)
        from era_sim.track_env import ERATrackVectorEnv
        from dataclasses import replace
        # rk4 with integration.substeps (5) RK4 steps (the default), with 2 and 1 (tracking.rk4_substeps:
        # docs/energy.md gives their accuracy), and the report's Euler
        for scheme, sub in (("rk4", None), ("rk4", 2), ("rk4", 1), ("report", None)):
            pt = load_params(n)
            tr = pt.plant.tracking
            pt = replace(pt, plant=replace(pt.plant, tracking=replace(
                tr, integrator=scheme, rk4_substeps=tr.rk4_substeps if sub is None else sub)))
            tenv = ERATrackVectorEnv(4096, params=pt)
            tenv.reset(seed=0)
            mot = rng.uniform(-1, 1, (8, 4096))
            kt = [0]

            def tstep():
                tenv.step((acts[kt[0] % 8], mot[kt[0] % 8]))
                kt[0] += 1
            tt = timeit(tstep)
            label = scheme if scheme == "report" else f"rk4 x{Plant(pt).rk4_steps}"
            print(f"  n={n:2d} ERATrackVectorEnv B=4096 ({label}, losses, motor, load): "
                  f"{4096 / tt / 1e6:6.2f} M env-steps/s = x{t / tt:.2f} the goal task's vector env")

    print("== greedy decision (one state, all 2^n actions)")
    for n in (10, 16):
        p = load_params(n)
        pol = load_policy("greedy", n=n)
        x, th, om, g = states(p, 1, rng)
        obs = np.concatenate([np.zeros(n), x[0], [th[0], om[0], g[0]]])
        t = timeit(lambda: pol.act(obs))
        n_ref = 1 << n if n <= 10 else 4096
        t_ref = timeit(lambda: [reference_step(p, x[0], th[0], om[0], g[0], a) for a in range(n_ref)],
                       min_time=0.3, min_reps=1) * (1 << n) / n_ref
        note = "" if n_ref == 1 << n else f" (extrapolated from {n_ref} actions)"
        print(f"  n={n:2d}: greedy {t * 1e3:8.3f} ms/decision | reference_step loop "
              f"{t_ref * 1e3:9.1f} ms{note} | ratio x{t_ref / t:,.0f}")
    if True:
        p = load_params(10)
        pol = load_policy("greedy", n=10)
        obs = np.concatenate([np.zeros((1000, 10)), *[np.atleast_2d(v).reshape(1000, -1)
                              for v in states(p, 1000, rng)]], axis=1)
        t = timeit(lambda: pol.act_batch(obs))
        print(f"  n=10 batched greedy B=1000: {t / 1000 * 1e6:8.1f} us/decision")


if __name__ == "__main__":
    main()
