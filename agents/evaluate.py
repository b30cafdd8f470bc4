"""Robustness episodes: the shipped policy driven by each perception front-end under each condition.

Every (condition, front-end) pair runs the same fixed episode seeds, so scenes are identical across
front-ends and only perception differs. Reports success rate with 95% Wilson intervals, collision
rate, mean return and mean deviation ratio per expert; writes Markdown, CSV and JSON, a plot of
success per condition and front-end, and a side-by-side GIF of one episode per front-end.

Full study: ``uno-gym evaluate uno_gym/Drive-v0 --episodes 30 --conditions all --front-ends all``.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from uno_gym import conditions as cond_lib
from uno_gym.perception.frontend import FRONT_END_NAMES, ORACLE

from .stats import wilson_interval

STUDY_FRONT_ENDS: tuple[str, ...] = ("oracle", "uno++", "uno", "ssma", "fusenet", "softmult", "noisyor", "rgb", "depth")
"""Front-ends of the study, in report order."""
STUDY_SCHEDULES: tuple[str, ...] = ("fog_rolling_in", "rgb_camera_failing")
"""Mid-episode schedules evaluated after the paper grid."""
DEFAULT_CONDITIONS: tuple[str, ...] = ("fog_0", "fog_100", "snow", "impulse_noise", "depth_shot_noise",
                                       "fog_rolling_in", "rgb_camera_failing")
"""The quick default subset (about 10 minutes on 2 cores); ``--conditions all`` runs the whole grid."""
VIDEO_CONDITION = "snow"
WEIGHTS = Path(__file__).resolve().parent / "weights"


@dataclass
class EvalConfig:
    """What the robustness study runs (saved next to its results)."""

    env_id: str = "uno_gym/Drive-v0"
    """Environment id."""
    episodes: int = 2
    """Episodes per (condition, front-end); the full study uses at least 30."""
    conditions: tuple[str, ...] = DEFAULT_CONDITIONS
    """Condition or schedule names."""
    front_ends: tuple[str, ...] = STUDY_FRONT_ENDS
    """Perception front-ends (each drives the same policy)."""
    seed: int = 1000
    """Base episode seed, shared by every front-end (sub-env i starts at seed + i)."""
    n_envs: int = 2
    """Parallel sub-environments (one worker process each)."""
    semantic_size: int = 32
    """Side of the semantic map fed to the policy."""
    video: bool = True
    """Write the side-by-side GIF."""
    video_steps: int = 80
    """Length cap of the GIF episode."""
    env_kwargs: dict = field(default_factory=dict)
    """Extra ``gym.make`` arguments (e.g. a smaller frame for quick tests)."""
    weights: str | None = None
    """Perception weights directory (None: the shipped weights of the environment)."""


def policy_path(env_id: str) -> Path:
    """Where the shipped policy for ``env_id`` lives."""
    return WEIGHTS / env_id.split("/")[-1].split("-")[0].lower() / "policy.zip"


def validate(cfg: EvalConfig) -> None:
    """Fail fast, before any episode runs, on unknown environments, front-ends or conditions."""
    import uno_gym

    if cfg.env_id not in uno_gym.envs.ENV_IDS:
        raise ValueError(f"unknown environment {cfg.env_id!r}; valid: {list(uno_gym.envs.ENV_IDS)}")
    valid_fe = (ORACLE, *FRONT_END_NAMES)
    bad = [f for f in cfg.front_ends if f not in valid_fe]
    if bad:
        raise ValueError(f"unknown front-end(s) {bad}; valid: {list(valid_fe)}")
    for name in cfg.conditions:
        if cond_lib.is_schedule_name(name):
            continue
        try:
            cond_lib.resolve(name)
        except ValueError as err:
            raise ValueError(f"{err}; or a schedule {list(cond_lib.SCHEDULES)}") from None
    if cfg.episodes < 1 or cfg.n_envs < 1:
        raise ValueError("episodes and n_envs must be positive")


def _make(env_id: str, env_kwargs: dict):
    def make():
        import uno_gym  # noqa: F401

        return gym.make(env_id, **env_kwargs)

    return make


def run_pair(vec_env, policy, front_end, condition: str, cfg: EvalConfig) -> list[dict]:
    """Run the fixed episodes of one (condition, front-end) pair on a raw RGB-D vector env."""
    from uno_gym.wrappers import VectorPerceptionObservation

    env = VectorPerceptionObservation(vec_env, front_end, (cfg.semantic_size, cfg.semantic_size))
    n = vec_env.num_envs
    quota = [len(range(i, cfg.episodes, n)) for i in range(n)]
    obs, infos = env.reset(seed=[cfg.seed + i for i in range(n)], options={"condition": condition})
    episodes: list[dict] = []
    done_count = [0] * n
    ret, length, dev_sum = np.zeros(n), np.zeros(n, int), [dict() for _ in range(n)]
    pending = np.zeros(n, bool)
    while any(d < q for d, q in zip(done_count, quota)):
        actions, _ = policy.predict(obs, deterministic=True)
        obs, rewards, term, trunc, infos = env.step(actions)
        for i in range(n):
            if pending[i]:  # this step was the autoreset of sub-env i
                pending[i] = False
                continue
            if done_count[i] >= quota[i]:
                continue
            ret[i] += rewards[i]
            length[i] += 1
            for name, vals in infos.get("deviation", {}).items():
                if not name.startswith("_"):
                    dev_sum[i][name] = dev_sum[i].get(name, 0.0) + float(vals[i])
            if term[i] or trunc[i]:
                episodes.append({
                    "seed_slot": i, "episode": done_count[i],
                    "success": bool(infos["is_success"][i]), "collision": bool(infos["collision"][i]),
                    "return": float(ret[i]), "length": int(length[i]),
                    "deviation": {k: v / length[i] for k, v in dev_sum[i].items()},
                })
                done_count[i] += 1
                ret[i], length[i], dev_sum[i] = 0.0, 0, {}
                pending[i] = True
    return episodes


def summarize(episodes: list[dict]) -> dict:
    """Success rate (+ Wilson 95%), collision rate, mean return/length and mean deviation per expert."""
    n = len(episodes)
    s = sum(e["success"] for e in episodes)
    lo, hi = wilson_interval(s, n)
    dev: dict[str, list[float]] = {}
    for e in episodes:
        for k, v in e["deviation"].items():
            dev.setdefault(k, []).append(v)
    return {
        "episodes": n, "success_rate": s / n if n else float("nan"), "success_ci95": [lo, hi],
        "collision_rate": sum(e["collision"] for e in episodes) / n if n else float("nan"),
        "mean_return": float(np.mean([e["return"] for e in episodes])) if n else float("nan"),
        "mean_length": float(np.mean([e["length"] for e in episodes])) if n else float("nan"),
        "mean_deviation": {k: float(np.mean(v)) for k, v in dev.items()},
    }


def run_study(cfg: EvalConfig, out_dir: str | Path, policy_file: str | Path | None = None,
              progress: bool = True) -> dict:
    """The whole study: every pair, then tables, plot and video in ``out_dir``; returns the results."""
    import torch

    from uno_gym.perception import load_front_end
    from uno_gym.perception.frontend import OracleFrontEnd

    from .policy import load_policy

    validate(cfg)
    torch.set_num_threads(1)
    policy_file = Path(policy_file) if policy_file else policy_path(cfg.env_id)
    if not policy_file.exists():
        raise ValueError(f"no policy at {policy_file}; train one with `uno-gym train-policy` or pass --policy")
    policy = load_policy(policy_file)
    env_short = cfg.env_id.split("/")[-1].split("-")[0]
    front_ends = {f: load_front_end(f, env=env_short, weights=cfg.weights) for f in cfg.front_ends if f != ORACLE}
    vec = gym.vector.AsyncVectorEnv([_make(cfg.env_id, cfg.env_kwargs) for _ in range(cfg.n_envs)],
                                    context="forkserver")
    num_classes = len(vec.get_attr("class_names")[0])
    front_ends = {f: OracleFrontEnd(num_classes) if f == ORACLE else front_ends[f] for f in cfg.front_ends}
    results: dict = {"config": asdict(cfg), "policy": str(policy_file), "pairs": {}}
    t0 = time.time()
    bar = tqdm(total=len(cfg.conditions) * len(cfg.front_ends) * cfg.episodes, unit="episode",
               desc="evaluate", disable=not progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        for cond in cfg.conditions:
            for fe_name, fe in front_ends.items():
                eps = run_pair(vec, policy, fe, cond, cfg)
                results["pairs"][f"{cond}|{fe_name}"] = {"condition": cond, "front_end": fe_name,
                                                         **summarize(eps), "per_episode": eps}
                bar.update(len(eps))
                bar.set_postfix(condition=cond, front_end=fe_name)
            (out / "results.json").write_text(json.dumps(results, indent=2))  # partial results survive a stop
    finally:
        vec.close()
        bar.close()
    results["seconds"] = round(time.time() - t0, 1)
    results["targets"] = targets(results, cfg)
    write_reports(results, cfg, out)
    if cfg.video:
        record_video(cfg, policy, front_ends, out / "episode.gif")
    return results


def _ood(names) -> list[str]:
    return [c for c in names if cond_lib.is_schedule_name(c) or not cond_lib.resolve(c).in_distribution]


def targets(results: dict, cfg: EvalConfig) -> dict:
    """The issue's targets: OOD success uno++/ssma and clean success uno++/oracle (where both ran)."""
    pairs = results["pairs"]

    def mean_success(fe, conds):
        vals = [pairs[f"{c}|{fe}"]["success_rate"] for c in conds if f"{c}|{fe}" in pairs]
        return float(np.mean(vals)) if vals else float("nan")

    ood = _ood(cfg.conditions)
    out = {}
    for fe in cfg.front_ends:
        out[f"ood_success:{fe}"] = mean_success(fe, ood)
        out[f"clean_success:{fe}"] = mean_success(fe, ["fog_0"])
    a, b = out.get("ood_success:uno++"), out.get("ood_success:ssma")
    if a is not None and b:
        out["ood_uno++_over_ssma"] = a / b
    a, b = out.get("clean_success:uno++"), out.get("clean_success:oracle")
    if a is not None and b:
        out["clean_uno++_over_oracle"] = a / b
    return out


def write_reports(results: dict, cfg: EvalConfig, out: Path) -> None:
    """results.json, results.csv, results.md and success.png."""
    (out / "results.json").write_text(json.dumps(results, indent=2))
    fields = ["condition", "front_end", "episodes", "success_rate", "success_ci95_low", "success_ci95_high",
              "collision_rate", "mean_return", "mean_length", "mean_deviation"]
    rows = []
    for p in results["pairs"].values():
        rows.append([p["condition"], p["front_end"], p["episodes"], p["success_rate"], p["success_ci95"][0],
                     p["success_ci95"][1], p["collision_rate"], p["mean_return"], p["mean_length"],
                     ";".join(f"{k}={v:.3f}" for k, v in p["mean_deviation"].items())])
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        w.writerows(rows)
    md = [f"# Robustness episodes: {cfg.env_id}\n",
          f"{cfg.episodes} episodes per pair, seeds {cfg.seed}+, policy `{Path(results['policy']).name}`, "
          f"{results.get('seconds', 0):.0f} s.\n",
          "\n## Success rate (95% Wilson interval)\n",
          "| condition | " + " | ".join(cfg.front_ends) + " |", "|---|" + "---|" * len(cfg.front_ends)]
    for c in cfg.conditions:
        cells = []
        for fe in cfg.front_ends:
            p = results["pairs"].get(f"{c}|{fe}")
            cells.append(f"{p['success_rate']:.2f} [{p['success_ci95'][0]:.2f}, {p['success_ci95'][1]:.2f}]" if p else "-")
        md.append(f"| {c} | " + " | ".join(cells) + " |")
    md += ["\n## Collision rate / mean return / mean deviation ratio (min over experts)\n",
           "| condition | front-end | collision | return | deviation |", "|---|---|---|---|---|"]
    for p in results["pairs"].values():
        dev = f"{min(p['mean_deviation'].values()):.2f}" if p["mean_deviation"] else "-"
        md.append(f"| {p['condition']} | {p['front_end']} | {p['collision_rate']:.2f} | {p['mean_return']:.2f} | "
                  f"{dev} |")
    md += ["\n## Targets\n"] + [f"- {k}: {v:.3f}" for k, v in results.get("targets", {}).items()]
    (out / "results.md").write_text("\n".join(md) + "\n")
    plot_success(results, cfg, out / "success.png")


def plot_success(results: dict, cfg: EvalConfig, path: Path) -> None:
    """Grouped bars of success per condition per front-end, with Wilson intervals."""
    from uno_gym.plots import grouped_bars

    def column(fe: str, key, default=np.nan) -> list[float]:
        return [key(results["pairs"][f"{c}|{fe}"]) if f"{c}|{fe}" in results["pairs"] else default
                for c in cfg.conditions]

    series = {fe: column(fe, lambda p: p["success_rate"]) for fe in cfg.front_ends}
    intervals = {fe: (column(fe, lambda p: p["success_ci95"][0]), column(fe, lambda p: p["success_ci95"][1]))
                 for fe in cfg.front_ends}
    grouped_bars(list(cfg.conditions), series, path, "success rate",
                 f"{cfg.env_id}: task success per condition and perception front-end", intervals, ylim=(0, 1.05))


def record_video(cfg: EvalConfig, policy, front_ends: dict, path: Path, condition: str = VIDEO_CONDITION) -> None:
    """One episode per front-end under ``condition``, chase views side by side, as a GIF; the inset in each
    panel's corner is the front-end's fused segmentation (argmax of the semantic map the policy sees)."""
    import cv2
    import imageio.v2 as imageio

    import uno_gym  # noqa: F401
    from uno_gym.wrappers import PerceptionObservation

    panels = []
    for name, fe in front_ends.items():
        env = PerceptionObservation(gym.make(cfg.env_id, render_mode="rgb_array", render_size=128, **cfg.env_kwargs), fe,
                                    (cfg.semantic_size, cfg.semantic_size))
        obs, _ = env.reset(seed=cfg.seed, options={"condition": condition})
        frames = []
        for _ in range(cfg.video_steps):
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            frame = env.render().copy()
            belief = env.unwrapped.class_colors[obs["semantic"].argmax(0)]  # what the policy is told it sees
            frame[:48, -48:] = cv2.resize(belief, (48, 48), interpolation=cv2.INTER_NEAREST)
            cv2.putText(frame, name, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
            if term or trunc:
                tag = "success" if info.get("is_success") else "collision" if info.get("collision") else "fail"
                cv2.putText(frame, tag, (3, 124), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1, cv2.LINE_AA)
                frames.append(frame)
                break
            frames.append(frame)
        env.close()
        panels.append(frames)
    length = max(len(p) for p in panels)
    video = [np.concatenate([p[min(t, len(p) - 1)] for p in panels], axis=1) for t in range(length)]
    imageio.mimsave(path, video, duration=0.1, loop=0)


def _csv(value: str, all_values: tuple[str, ...]) -> tuple[str, ...]:
    if value == "all":
        return all_values
    return tuple(v.strip() for v in value.split(",") if v.strip())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("env_id", help="environment id, e.g. uno_gym/Drive-v0")
    p.add_argument("--episodes", type=int, default=EvalConfig.episodes, help="episodes per (condition, front-end)")
    p.add_argument("--conditions", default=",".join(DEFAULT_CONDITIONS),
                   help="comma-separated conditions/schedules, or 'all' (paper grid + schedules)")
    p.add_argument("--front-ends", default=",".join(STUDY_FRONT_ENDS), help="comma-separated front-ends, or 'all'")
    p.add_argument("--seed", type=int, default=EvalConfig.seed, help="base episode seed")
    p.add_argument("--n-envs", type=int, default=EvalConfig.n_envs, help="parallel sub-environments")
    p.add_argument("--policy", default=None, help="policy zip (default: the shipped one)")
    p.add_argument("--out", default=None, help="results directory (default results/evaluate/<env>)")
    p.add_argument("--no-video", action="store_true", help="skip the side-by-side GIF")
    p.add_argument("--weights", default=None, help="perception weights directory (default: the shipped ones)")


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """EvalConfig from CLI arguments (validated)."""
    cfg = EvalConfig(env_id=args.env_id, episodes=args.episodes,
                     conditions=_csv(args.conditions, (*cond_lib.names(), *STUDY_SCHEDULES)),
                     front_ends=_csv(args.front_ends, STUDY_FRONT_ENDS), seed=args.seed, n_envs=args.n_envs,
                     video=not args.no_video, weights=args.weights)
    validate(cfg)
    return cfg


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    out = Path(args.out or f"results/evaluate/{cfg.env_id.split('/')[-1]}")
    results = run_study(cfg, out, args.policy)
    print((out / "results.md").read_text())
    return 0 if results["pairs"] else 1
