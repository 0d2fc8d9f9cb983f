"""`python launch/train.py --data data/forest-d10-n8 --out my-model.pt`: train the policy.

Behavioural cloning on the missions `launch/collect.py` wrote (agent/policy/training.py: the paper's
losses, Adam 1e-3, 200 epochs of which the first 50 without the QP layer). The network's limits,
horizon and range come from the data set's own metadata, so the checkpoint fits the scenario it was
collected on (the learned planner refuses a checkpoint for other limits). Writes the checkpoint
whenever the validation loss improves (atomically), `<out>.history.json` after every epoch and
`<out>.losses.png` at the end. A line of progress per epoch.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agent.planners import DroneConfig
from agent.planners.settings import DEFAULT_CORRIDOR_RADII, DEFAULT_CORRIDOR_SHARE, PlannerSettings, resolve
from agent.policy.checkpoint import load_checkpoint, save_checkpoint
from agent.policy.config import POINT_ENCODERS, Q_BASES, PolicyConfig, default_config
from agent.policy.dataset import DatasetError, MissionData, load_mission
from agent.policy.files import project_path, write_atomically, write_json_atomically
from agent.policy.model import PolicyNet, kaiming_init_
from agent.policy.training import (
    PAPER_POINT_WEIGHTS,
    TrainConfig,
    graphs_from_missions,
    label_feature_angles,
    train,
)
from agent.scan_guide import GOAL_SOURCES
from comms.ranges import parse_ranges
from launch.evaluation.missions import evaluate
from launch.paths import ROOT
from world.scenarios import load_scenario
from world.sim import attitude_from_acceleration


def load_missions(folder: Path, limit: int | None = None) -> list[MissionData]:
    files = sorted(folder.glob("mission-*.npz"))[:limit]
    if not files:
        raise DatasetError(f"{folder}: no mission-*.npz files (run launch/collect.py first)")
    missions = [load_mission(f) for f in files]
    for f, m in zip(files, missions, strict=True):
        m.meta.setdefault("file", str(f))
    return missions


def _usable(mission: MissionData) -> bool:
    """DAgger rounds always; expert missions unless they ran to the end and failed (cut short is fine)."""
    outcome = mission.meta.get("outcome", {})
    failed = outcome.get("completed", True) and not outcome.get("success", True)
    return int(mission.meta.get("round", 0)) > 0 or not failed


_LIMIT_KEYS = ("v_max", "a_max", "horizon", "sensing_range", "radius")


def check_limits(missions: list[MissionData]) -> None:
    """Every mission must share the drone's limits: the network is built for one set."""
    first = {k: missions[0].meta[k] for k in _LIMIT_KEYS}
    for m in missions:
        if {k: m.meta[k] for k in _LIMIT_KEYS} != first:
            raise DatasetError(f"{m.meta['file']}: limits differ from {missions[0].meta['file']}'s: {first}")


def plot_history(history: list[dict[str, Any]], path: Path) -> None:
    """Train and validation loss terms per epoch, one panel per term (log scale where positive), and
    the closed-loop checks (share of missions and of drones that succeeded) where there were any."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terms = [t for t in ("total", "trajectory", "collision", "dmon") if t in history[0]["train"]]
    flown = [row for row in history if row.get("closed_loop")]
    panels = len(terms) + (1 if flown else 0)
    fig, axes = plt.subplots(1, panels, figsize=(4 * panels, 3.2), squeeze=False)
    epochs = [row["epoch"] for row in history]
    qp_from = next((row["epoch"] for row in history if row["qp"]), None)
    for ax, term in zip(axes[0], terms, strict=False):
        values = [row["train"][term] for row in history]
        ax.plot(epochs, values, label="train")
        if "validation" in history[0]:
            values += [row["validation"][term] for row in history]
            ax.plot(epochs, [row["validation"][term] for row in history], label="validation")
        if qp_from is not None:
            ax.axvline(qp_from, color="grey", linestyle=":", label="QP layer on")
        ax.set_title(term)
        ax.set_xlabel("epoch")
        if min(values) > 0:  # DMoN's spectral term is negative
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if flown:
        ax = axes[0][-1]
        x = [row["epoch"] for row in flown]
        ax.plot(
            x,
            [r["closed_loop"]["successes"] / r["closed_loop"]["missions"] for r in flown],
            "o-",
            label="missions succeeded",
        )
        ax.plot(
            x,
            [r["closed_loop"]["reached"] / r["closed_loop"]["drones"] for r in flown],
            "s--",
            label="drones reached",
        )
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(f"closed loop, seeds {flown[0]['closed_loop']['seeds']}")
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def scenario_for(data_meta: dict[str, Any]) -> Path:
    """The shipped scenario file the data set was collected on (for the closed-loop check)."""
    return ROOT / "scenarios" / f"{data_meta['scenario']}.yaml"


def eval_settings(scenario: Path, path: Path, corridor: str | None, share: float | None) -> PlannerSettings:
    """The closed-loop check's planner: the learned one on the model saved at `path`, with the
    --eval-corridor flags as given, else as `evaluate.py --planner learned` flies it in `scenario`
    (agent/planners/settings.py: its default scan corridor)."""
    drone = DroneConfig.from_scenario(load_scenario(scenario))
    return resolve(
        drone, sim_time=True, planner="learned", checkpoint=str(path), corridor=corridor, corridor_share=share
    )


def closed_loop_check(
    model: PolicyNet,
    scenario: Path,
    seeds: list[int],
    workers: int,
    settings: PlannerSettings,
) -> dict[str, Any]:
    """Save the model as it is now where `settings` (eval_settings) names its checkpoint, fly it on
    `seeds` in process (launch/evaluate.py) and summarise."""
    corridor = settings.corridor
    threads = torch.get_num_threads()  # the learned planner pins torch to one thread
    save_checkpoint(
        Path(str(settings.checkpoint)), model, meta={"purpose": "closed-loop check during training"}
    )
    try:
        report = evaluate(str(scenario), seeds, settings, workers=workers, quiet=True)
    finally:
        torch.set_num_threads(threads)
    s = report["summary"]
    return {
        "scenario": report["scenario"],
        "seeds": seeds,
        "corridor_m": None if corridor is None else corridor.clearance_m,
        "corridor_share": None if corridor is None else corridor.share,
        "missions": s["missions"],
        "successes": s["successes"],
        "drones": s["drones"],
        "reached": s["reached"],
        "collisions": s["collisions"],
        "per_seed": [
            {k: r[k] for k in ("seed", "success", "reached", "collisions")} for r in report["seeds"]
        ],
    }


def attitude_of(accelerations: np.ndarray) -> np.ndarray:
    """The world's kinematic attitude rule over many accelerations (n, 3) -> quaternions (n, 4)."""
    return np.array([attitude_from_acceleration(a) for a in accelerations])


def policy_config_from_args(args: argparse.Namespace, meta: dict[str, Any]) -> PolicyConfig:
    """The network's configuration: its limits, horizon and range from the data set's metadata, the
    architecture switches (ablations included) from the command line."""
    return default_config().replace(
        v_max=tuple(meta["v_max"]),
        a_max=tuple(meta["a_max"]),
        horizon=meta["horizon"],
        R=meta["sensing_range"],
        point_encoder=args.point_encoder,
        q_residual=args.q_residual,
        q_base=args.q_base,
        q_goal_fade_m=args.q_goal_fade_m,
        q_scale=args.q_scale,
        use_acceleration=not args.no_acceleration_input,
        goal_source=args.goal_source,
        guide_clearance_m=args.guide_clearance,
        guide_narrow_m=tuple(args.guide_narrow),
        gnn=not args.no_gnn,
        use_constraint=not args.no_constraint,
    )


def build_parser() -> argparse.ArgumentParser:
    defaults = TrainConfig()
    parser = argparse.ArgumentParser(prog="launch/train.py", description=__doc__)
    parser.add_argument(
        "--data", type=Path, nargs="+", required=True, help="folder(s) of mission-*.npz files"
    )
    parser.add_argument("--out", type=Path, required=True, help="checkpoint path (.pt)")
    parser.add_argument("--epochs", type=int, default=defaults.epochs)
    parser.add_argument("--qp-after", type=int, default=defaults.qp_after, help="epochs before the QP layer")
    parser.add_argument("--batch", type=int, default=defaults.batch_graphs, help="graphs (ticks) per batch")
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument("--lr-schedule", choices=("constant", "cosine"), default=defaults.lr_schedule)
    parser.add_argument(
        "--q-residual",
        action="store_true",
        help="the trajectory branch learns the deviation from flying on at the current velocity",
    )
    parser.add_argument(
        "--q-base",
        choices=Q_BASES,
        default="velocity",
        help="with --q-residual: deviate from flying on at the current velocity or from the ramp to the goal",
    )
    parser.add_argument(
        "--q-goal-fade-m",
        type=float,
        default=0.0,
        help="with --q-base goal: the branch's authority fades to zero within this distance of the goal",
    )
    parser.add_argument("--q-scale", type=float, default=1.0, help="metres per unit of the branch's output")
    parser.add_argument(
        "--no-acceleration-input",
        action="store_true",
        help="the network reads neither acceleration nor attitude (against copying the expert's turn)",
    )
    # The paper's ablations (launch/evaluation/study.py MODEL_PLANNERS): each trains its own model from
    # scratch.
    parser.add_argument(
        "--no-gnn",
        action="store_true",
        help='"ours w/o GNN": plain MLP layers, nothing exchanged with neighbours',
    )
    parser.add_argument(
        "--no-constraint",
        action="store_true",
        help='"ours w/o opt": no collision branch, no learned row in the QP (only velocity and acceleration)',
    )
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--collision-weight", type=float, default=defaults.collision_weight)
    parser.add_argument("--dmon-weight", type=float, default=defaults.dmon_weight)
    parser.add_argument(
        "--paper-losses",
        action="store_true",
        help="the paper's literal recipe: L_g summed, L_q on all 30 numbers, split by tick, no turns",
    )
    parser.add_argument("--missions", type=int, default=None, help="use only the first N mission files")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--init", type=Path, default=None, help="start from this checkpoint's weights")
    parser.add_argument(
        "--point-encoder",
        default="pointnet_dmon",
        choices=POINT_ENCODERS,
        help="the paper's DMoN, or an ablation (max-pool; PointNet++)",
    )
    parser.add_argument(
        "--goal-source",
        default="straight",
        choices=GOAL_SOURCES,
        help="the goal feature: the goal on the R-sphere (the paper's) or the scan guide's local goal"
        " (agent/scan_guide.py, where the sensed expert's labels head)",
    )
    parser.add_argument(
        "--guide-clearance",
        type=float,
        default=None,
        metavar="M",
        help="the scan guide's standoff from every return for the goal feature (default: the guide's, 0.6 m;"
        " match it to the corridor you fly: clearance / share)",
    )
    parser.add_argument(
        "--guide-narrow",
        type=float,
        nargs="*",
        default=[],
        metavar="M",
        help="the narrower standoffs the goal feature's scan guide falls back on in a passage"
        " (PolicyConfig.guide_narrow_m; the model then flies narrow passages by default; match the data's"
        " collect.py --guide-narrow; default none)",
    )
    parser.add_argument(
        "--kaiming", action="store_true", help="He initialisation of the ReLU layers (model.kaiming_init_)"
    )
    parser.add_argument(
        "--dmon-init-scale",
        type=float,
        default=1.0,
        help="multiply DMoN's initial assignment weights (breaks the uniform-assignment saddle, where "
        "the 51 cluster values are all alike and DMoN's losses have zero gradient)",
    )
    parser.add_argument(
        "--eval-seeds", default="200-203", help="held-back seeds flown for model selection ('' = none)"
    )
    parser.add_argument("--eval-every", type=int, default=5, help="epochs between closed-loop checks")
    parser.add_argument("--eval-workers", type=int, default=2, help="processes for the closed-loop check")
    parser.add_argument(
        "--eval-corridor",
        default=None,
        metavar="CLEARANCE_M|off",
        help="the closed-loop checks' scan corridor (the shipped planner's safety layer, agent/corridor.py;"
        f" default, as evaluate.py flies the learned planner: {DEFAULT_CORRIDOR_RADII:g} drone radii)",
    )
    parser.add_argument(
        "--eval-corridor-share",
        type=float,
        default=None,
        help="with the corridor: the fraction of each return's distance a drone may claim (default"
        f" {DEFAULT_CORRIDOR_SHARE:g})",
    )
    parser.add_argument("--fresh", action="store_true", help="ignore <out>.resume.pt and start over")
    parser.add_argument(
        "--include-failed",
        action="store_true",
        help="also train on expert missions that failed (a drone stuck until the timeout)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        paper = {}
        if args.paper_losses:
            paper = dict(
                collision_per_sample=False,
                point_weights=PAPER_POINT_WEIGHTS,
                split_by="tick",
                split=(0.6, 0.3, 0.1),
                augment_yaw=False,
            )
        config = TrainConfig(
            epochs=args.epochs,
            qp_after=args.qp_after,
            lr=args.lr,
            lr_schedule=args.lr_schedule,
            batch_graphs=args.batch,
            seed=args.seed,
            collision_weight=args.collision_weight,
            dmon_weight=args.dmon_weight,
            **paper,
        )
        missions = [m for folder in args.data for m in load_missions(folder, args.missions)]
        check_limits(missions)
        if not args.include_failed:
            # An expert mission that failed holds a drone dithering until the timeout; DAgger
            # missions (round > 0) are kept whatever the learner did.
            failed = [m for m in missions if not _usable(m)]
            missions = [m for m in missions if _usable(m)]
            for m in failed:
                print(f"train: leaving out {m.meta['file']} (the expert failed there)", flush=True)
            if not missions:
                raise DatasetError("every expert mission failed: nothing to learn from (--include-failed)")
        eval_seeds = list(parse_ranges(args.eval_seeds, "--eval-seeds")) if args.eval_seeds.strip() else []
        if args.eval_every < 1:
            raise ValueError("--eval-every must be >= 1")
    except (DatasetError, ValueError) as err:
        print(f"train: {err}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    meta = missions[0].meta
    policy_config = policy_config_from_args(args, meta)
    start = time.perf_counter()
    graphs = graphs_from_missions(missions, policy_config)
    rounds = sorted({int(m.meta.get("round", 0)) for m in missions})
    print(
        f"train: {len(missions)} missions (rounds {rounds}), {int(graphs.agent_mask.sum())} samples in"
        f" {len(graphs)} graphs (loaded in {time.perf_counter() - start:.0f} s)",
        flush=True,
    )
    angles = label_feature_angles(graphs)
    if angles is not None:
        print(
            f"train: labels' end points vs the {policy_config.goal_source} goal feature: median"
            f" {angles['median']:.1f} deg, p90 {angles['p90']:.1f}, {100 * angles['over_20']:.0f} % over 20",
            flush=True,
        )
    torch.manual_seed(config.seed)
    model = PolicyNet(policy_config)
    if args.init is not None:
        model.load_state_dict(load_checkpoint(args.init).model.state_dict())
        print(f"train: starting from {args.init}", flush=True)
    else:
        if args.kaiming:
            kaiming_init_(model)
        if model.dmon is not None and args.dmon_init_scale != 1.0:
            with torch.no_grad():
                model.dmon.assign.weight.mul_(args.dmon_init_scale)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    history_path = args.out.with_suffix(".history.json")
    resume_path = args.out.with_suffix(".resume.pt")
    resume = None
    if resume_path.exists() and not args.fresh:
        resume = torch.load(resume_path, map_location="cpu", weights_only=True)
        model.load_state_dict(resume["model"])
        print(f"train: resuming {resume_path} after epoch {resume['epoch'] + 1}", flush=True)
    sources = {
        "data": [project_path(folder) for folder in args.data],
        "missions": [[m.meta["seed"], int(m.meta.get("round", 0))] for m in missions],
        "scenario": meta["scenario"],
        "samples": int(graphs.agent_mask.sum()),
        "label_feature_angle_deg": angles,
        "train_config": dataclasses.asdict(config),
        "init": project_path(args.init) if args.init else None,
        "dmon_init_scale": args.dmon_init_scale,
        "kaiming_init": args.kaiming,
        "command": ["launch/train.py", *map(project_path, argv if argv is not None else sys.argv[1:])],
    }

    def on_best(epoch: int, row: dict[str, Any]) -> None:
        save_checkpoint(args.out, model, meta={**sources, "epoch": epoch, "selected_on": row})

    def progress(epoch: int, row: dict[str, Any]) -> None:
        val, tr = row.get("validation", {}), row["train"]
        line = (
            f"train: epoch {epoch + 1}/{config.epochs}{' (QP)' if row['qp'] else ''}"
            f" train q {tr['trajectory']:.4f} g {tr.get('collision', float('nan')):.3f}"
            f" | validation q {val.get('trajectory', float('nan')):.4f}"
            f" g {val.get('collision', float('nan')):.3f}"
            f" sign acc {val.get('g_sign_accuracy', float('nan')):.3f}"
            f" (base {val.get('g_base_rate', float('nan')):.3f})"
            f" rejects expert {val.get('g_rejects_expert', float('nan')):.3f}"
            f" entropy {val.get('assignment_entropy', float('nan')):.3f} | {row['wall_s']:.0f} s"
        )
        closed = row.get("closed_loop")
        if closed:
            line += (
                f" | flown: {closed['successes']}/{closed['missions']} missions,"
                f" {closed['reached']}/{closed['drones']} drones, {closed['collisions']} collisions"
                f" ({closed['wall_s']:.0f} s)"
            )
        print(line, flush=True)

    def snapshot(state: dict[str, Any]) -> None:
        """After every epoch: what a resumed run needs, and the history so far (nothing lost on a stop)."""
        write_atomically(resume_path, lambda f: torch.save(state, f))
        write_json_atomically(history_path, state["history"], indent=1)

    closed_loop = None
    if eval_seeds:
        scenario = scenario_for(meta)
        eval_path = args.out.with_suffix(".eval.pt")
        try:
            checked = eval_settings(scenario, eval_path, args.eval_corridor, args.eval_corridor_share)
        except ValueError as err:
            print(
                f"train: the closed-loop checks (--eval-corridor, --eval-corridor-share): {err}",
                file=sys.stderr,
            )
            return 2

        def closed_loop(epoch: int) -> dict[str, Any]:
            return closed_loop_check(model, scenario, eval_seeds, args.eval_workers, checked)

    final = train(
        model,
        graphs,
        config,
        progress=progress,
        on_best=on_best,
        closed_loop=closed_loop,
        eval_every=args.eval_every,
        attitude=attitude_of if config.augment_yaw else None,
        resume=resume,
        snapshot=snapshot,
    )
    write_json_atomically(history_path, final, indent=1)
    plot_history(final, args.out.with_suffix(".losses.png"))
    test = final[-1].get("test")
    if test:
        print(
            f"train: test split (last epoch's model) q {test['trajectory']:.4f},"
            f" g sign accuracy {test.get('g_sign_accuracy', float('nan')):.3f}"
            f" (base rate {test.get('g_base_rate', float('nan')):.3f}),"
            f" g rejects the expert's plan {test.get('g_rejects_expert', float('nan')):.3f}",
            flush=True,
        )
    print(f"train: checkpoint {args.out} (selected), history {history_path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
