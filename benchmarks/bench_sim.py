"""ERA simulator benchmark (prints figures; no timing asserts).

    PYTHONPATH=src/era_sim:src/era_controller .venv/bin/python benchmarks/bench_sim.py

Reports: single env step time; batched model control-steps/s (and the vector
env with autoreset) for B = 1024, 4096 at n = 5, 10; greedy decision time at
n = 10, 16; and, in the same run, the plain per-arm Python loop over the same
equations (``reference_step``) with the speed-up ratio; the tracking vector
env against the goal task's vector env (each integrator, the goal env timed
beside each figure), and at n = 5 what a tracking step cannot do without,
timed alone against the goal env's step (the ceiling of any env wrapper).
"""
import time
from dataclasses import replace

import numpy as np

from benchlib import record
from era_sim.env import ERAEnv, ERAVectorEnv
from era_sim.model import ERAModel, reference_step
from era_sim.params import load_params
from era_sim.plant import Plant
from era_sim.tasks import draw_tasks
from era_sim.track_env import ERATrackVectorEnv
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


def median_ratio(base_fn, fn, rounds=5, min_time=0.2):
    """(median of base/fn time ratios, median base time, median fn time, min, max
    ratio) over ``rounds`` rounds, each timing the baseline just before: the
    machine's speed moves within a run, so each figure gets the baseline
    measured beside it."""
    pairs = [(timeit(base_fn, min_time), timeit(fn, min_time)) for _ in range(rounds)]
    r = sorted(b / f for b, f in pairs)
    return (r[len(r) // 2], sorted(b for b, _ in pairs)[len(r) // 2], sorted(f for _, f in pairs)[len(r) // 2],
            r[0], r[-1])


def rhs_evaluations(th, om, evals):
    """An operation-count floor, not the physics: ``evals`` evaluations of a
    right-hand side with the plant's terms on B arms, each the two
    transcendental terms (gravity's cos, Coulomb's tanh), one in-place numpy
    operation for each other term (springs, damping, motor and load) and the
    stage's state update; nothing booked, nothing checked, nothing allocated."""
    tau, tmp, t, o = np.empty_like(th), np.empty_like(th), th.copy(), om.copy()
    for _ in range(evals):
        np.cos(t, out=tau)                                   # gravity
        tau += np.tanh(o, out=tmp)                           # Coulomb friction
        tau -= np.multiply(o, 0.3, out=tmp)                  # damping
        tau -= np.multiply(t, 0.2, out=tmp)                  # springs
        tau += 0.1                                           # motor + load
        o += np.multiply(tau, 1e-4, out=tmp)                 # stage velocity
        t += np.multiply(o, 1e-4, out=tmp)                   # stage angle
    return t


def tracking_vs_goal(n, vstep, rng, acts):
    """The tracking task (plant with losses, motor and load) against the goal
    task's vector env, its same-run baseline, for each integrator; then what
    the tracking step cannot do without, timed alone against the same baseline:
    a ceiling for any env wrapper around today's plant and tasks."""
    B = 4096
    rows = []
    # rk4 with integration.substeps (5) RK4 steps (the default), with 2 and 1 (tracking.rk4_substeps:
    # docs/energy.md gives their accuracy), and the report's Euler
    for scheme, sub in (("rk4", None), ("rk4", 2), ("rk4", 1), ("report", None)):
        pt = load_params(n)
        tr = pt.plant.tracking
        pt = replace(pt, plant=replace(pt.plant, tracking=replace(
            tr, integrator=scheme, rk4_substeps=tr.rk4_substeps if sub is None else sub)))
        tenv = ERATrackVectorEnv(B, params=pt)
        tenv.reset(seed=0)
        mot = rng.uniform(-1, 1, (8, B))
        kt, ends = [0], [0]

        def tstep():
            _, _, te, tru, _ = tenv.step((acts[kt[0] % 8], mot[kt[0] % 8]))
            ends[0] += int(np.count_nonzero(te | tru))
            kt[0] += 1
        for _ in range(300):                 # past the synchronised first episodes: resets at their steady rate
            tstep()
        kt[0] = ends[0] = 0
        r, tg, tt, lo, hi = median_ratio(vstep, tstep)
        resets = ends[0] / max(kt[0], 1)
        plant = Plant(pt)
        label = scheme if scheme == "report" else f"rk4 x{plant.rk4_steps}"
        print(f"  n={n:2d} ERATrackVectorEnv B={B} ({label}, losses, motor, load): {B / tt / 1e6:6.2f} M env-steps/s"
              f" = x{r:.2f} the goal task's vector env ({B / tg / 1e6:.2f} M/s beside it; rounds x{lo:.2f}-x{hi:.2f})")
        default = scheme == "rk4" and sub is None
        record(f"track_n{n}_{scheme}_{sub or 'default'}",
               f"tracking vector env, n = {n}, {B:,} arms ({label}{', the default' if default else ''})",
               B / tt / 1e6, "M env-steps/s", baseline=B / tg / 1e6, baseline_what="the goal task's vector env",
               ratio=r, ratio_what=f"the goal task's vector env (median of rounds x{lo:.2f}-x{hi:.2f})",
               readme=n == 5 and default)
        rows.append((label, pt, plant, resets))
    if n != 5:
        return
    print(f"== n=5 B={B}: what a tracking step cannot do without, timed alone, against the goal env's step")
    p = rows[0][1]
    th = rng.uniform(0.4 * p.angle_min, 0.4 * p.angle_max, B)
    om = rng.uniform(-1.0, 1.0, B)
    x = -np.asarray(p.r)[None, :] * th[:, None]
    a, prev, mot = rng.integers(0, 1 << n, B), rng.integers(0, 1 << n, B), rng.uniform(-1, 1, B)
    horizon = p.plant.tracking.episode_steps + p.plant.tracking.lookahead
    tasks = draw_tasks(p, [np.random.default_rng(i) for i in range(B)], horizon)
    t0 = rng.integers(0, p.plant.tracking.episode_steps, B) / p.control_rate_hz
    for j, (label, pt, plant, resets) in enumerate(rows):
        k = int(round(resets))
        gens = [np.random.default_rng(10_000 + i) for i in range(k)]
        load = tasks.load_at_offsets(t0, plant.load_offsets)
        stored = plant.state_energy(x, th, om)
        evals = 4 * plant.rk4_steps if plant.scheme == "rk4" else p.substeps   # 4 a RK4 step, 1 an Euler substep
        parts = {"plant step (Plant.step: physics, outcome, energy)":
                 lambda: plant.step(x, th, om, prev, a, mot, load, stored=stored, checked=True),
                 "load at its sample times (load_at_offsets)": lambda: tasks.load_at_offsets(t0, plant.load_offsets),
                 f"the tasks of {k} resetting arms (draw_tasks; the run's mean)":   # (their generators move on:
                 lambda: draw_tasks(pt, gens, horizon)}                          # other draws, the same cost)
        print(f"  {label}:")
        total = 0.0
        for i, (what, fn) in enumerate(parts.items()):
            r, tg, tp, _, _ = median_ratio(vstep, fn, rounds=3, min_time=0.15)
            total += 1.0 / r
            print(f"    {what:58s} {tp * 1e3:6.3f} ms = {1 / r:5.2f} of the goal env's step ({tg * 1e3:.3f} ms)")
            record(f"track_part_{j}_{i}",
                   f"n = 5 tracking step ({label}), alone: {what}", tp * 1e3, "ms", baseline=tg * 1e3,
                   baseline_what="the goal env's step", ratio=1 / r, ratio_what="of the goal env's step")
        print(f"    {'together':58s} {'':9s} {total:5.2f}: a wrapper around them reaches at most x{1 / total:.2f}")
        record(f"track_parts_{j}_together",
               f"n = 5 tracking step ({label}): those parts together", total, "goal env steps",
               ratio=1 / total, ratio_what="the goal env's speed at most, for a wrapper around them")
        r, tg, tp, _, _ = median_ratio(vstep, lambda: rhs_evaluations(th, om, evals), rounds=3, min_time=0.15)
        print(f"    {f'bare {evals} right-hand-side evaluations (op-count floor)':58s} {tp * 1e3:6.3f} ms = "
              f"{1 / r:5.2f} of the goal env's step ({tg * 1e3:.3f} ms)")
        record(f"track_floor_{j}",
               f"n = 5 tracking step ({label}): bare {evals} right-hand-side evaluations (op-count floor)",
               tp * 1e3, "ms", baseline=tg * 1e3, baseline_what="the goal env's step", ratio=1 / r,
               ratio_what="of the goal env's step")


def euler_floor(m, x, a, th, om):
    """An operation-count floor of ERAModel.step on the same arrays, not the
    physics: each of step's terms as one in-place numpy pass (each cos and sin
    once), nothing allocated: the action's bits and stiffness gathered, the
    springs' torque (B, n) and its sum, the substeps over (B,), the new
    displacements and their two range checks (B, n), the outcome's
    comparisons and the three energies."""
    B, n = x.shape
    tau, tmp, S, work, t, o, T0, K = (np.empty(B) for _ in range(8))
    c0, u, xn = np.empty((B, n)), np.empty((B, n)), np.empty((B, n))
    bad = np.empty((B, n), dtype=bool)
    np.take(m.action_bits, a, axis=0, out=u)
    np.take(m.stiffness_table, a, out=K)
    np.multiply(x, 2.0, out=c0)                             # r (k x + b): three passes
    c0 += 1.0
    c0 *= 0.5
    c0 *= u
    T0[:] = 0.0
    for i in range(n):
        T0 += c0[:, i]
    t[:], o[:], S[:], work[:] = th, om, 0.0, 0.0
    for _ in range(m.params.substeps):
        np.multiply(K, S, out=tau)
        np.subtract(T0, tau, out=tau)                       # spring torque
        np.cos(t, out=tmp)
        tmp *= 3.0
        np.subtract(tau, tmp, out=tmp)                      # minus gravity
        np.multiply(o, 0.01, out=S)                         # dth (into S: a pass, not the sum)
        work += S
        t += S
        tmp *= 0.5
        o += tmp
    np.multiply(u, 0.5, out=xn)                             # x - u r S: three passes
    xn *= S[:, None]
    np.subtract(x, xn, out=xn)
    np.greater(xn, 0.1, out=bad)
    bad.any(axis=1)
    np.less(xn, -0.1, out=bad)
    bad.any(axis=1)
    np.less(t, 0.2, out=bad[:, 0])                          # angle, goal window, velocity: four comparisons
    np.greater(t, -0.2, out=bad[:, 0])
    np.less(o, 0.05, out=bad[:, 0])
    np.greater(o, -0.05, out=bad[:, 0])
    np.multiply(xn, 0.5, out=c0)                            # elastic: three passes and the row sum
    c0 += 1.0
    c0 *= xn
    tau[:] = 0.0
    for i in range(n):
        tau += c0[:, i]
    np.sin(t, out=tmp)                                      # gravitational
    np.multiply(o, o, out=tmp)                              # kinetic
    return t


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
    record("env_step_n5", "single env step (ERAEnv.step, n = 5); no same-run baseline", t * 1e6, "us")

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
            t_floor = timeit(lambda: euler_floor(m, x[:B], a, th[:B], om[:B]))
            print(f"           against an op-count floor on the same arrays (euler_floor: in-place passes only): "
                  f"{t_floor * 1e3:.3f} ms/batch, the step x{t / t_floor:.2f} of it")
            record(f"batched_n{n}_b{B}_floor", f"batched control steps, n = {n}, {B:,} arms, against an op-count "
                   "floor on the same arrays", t * 1e3, "ms/batch", baseline=t_floor * 1e3,
                   baseline_what="euler_floor (in-place passes only)", ratio=t / t_floor,
                   ratio_what="the floor's time")
            record(f"batched_n{n}_b{B}", f"batched control steps (ERAModel.step), n = {n}, {B:,} arms",
                   rate / 1e6, "M control-steps/s", baseline=1 / t_ref / 1e6,
                   baseline_what="per-arm Python loop (reference_step)", ratio=rate * t_ref,
                   ratio_what="the speed of the per-arm Python loop", readme=n == 10 and B == 1024)
        venv = ERAVectorEnv(num_envs=4096, n=n)
        venv.reset(seed=0)
        acts = rng.integers(0, 1 << n, (8, 4096))
        k = [0]

        def vstep():
            venv.step(acts[k[0] % 8])
            k[0] += 1
        t = timeit(vstep)
        print(f"  n={n:2d} ERAVectorEnv B=4096 (autoreset, random actions): {4096 / t / 1e6:6.2f} M env-steps/s")
        record(f"vector_env_n{n}", f"goal vector env (ERAVectorEnv, autoreset), n = {n}, 4,096 arms",
               4096 / t / 1e6, "M env-steps/s", baseline=rate / 1e6, baseline_what="ERAModel.step, 4,096 arms (above)",
               ratio=4096 / t / rate, ratio_what="the speed of the bare model step")
        tracking_vs_goal(n, vstep, rng, acts)

    print("== greedy decision (one state, all 2^n actions)")
    t_greedy = {}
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
        record(f"greedy_n{n}", f"greedy decision, n = {n} (one state, all 2^n actions)", t * 1e3, "ms",
               baseline=t_ref * 1e3, baseline_what=f"per-arm Python loop over the same actions{note}",
               ratio=t_ref / t, ratio_what="the speed of the per-arm Python loop", readme=True)
        t_greedy[n] = t
    if True:
        p = load_params(10)
        pol = load_policy("greedy", n=10)
        obs = np.concatenate([np.zeros((1000, 10)), *[np.atleast_2d(v).reshape(1000, -1)
                              for v in states(p, 1000, rng)]], axis=1)
        t = timeit(lambda: pol.act_batch(obs))
        print(f"  n=10 batched greedy B=1000: {t / 1000 * 1e6:8.1f} us/decision")
        record("greedy_batched_n10", "batched greedy decision, n = 10, 1,000 states", t / 1000 * 1e6, "us",
               baseline=t_greedy[10] * 1e6, baseline_what="one-state greedy decision, n = 10 (above)",
               ratio=t_greedy[10] / (t / 1000), ratio_what="the speed of one-state decisions")


if __name__ == "__main__":
    main()
