"""`python launch/train.py --data data/forest-d10-n8 --out models/forest-d10-n8.pt`: train the policy.

Behavioural cloning on the missions `launch/collect.py` wrote (agent/policy/training.py: the paper's
losses, Adam 1e-3, 200 epochs of which the first 50 without the QP layer). The network's limits,
horizon and range come from the data set's own metadata, so the checkpoint fits the scenario it was
collected on (the learned planner refuses a checkpoint for other limits). Writes the checkpoint
whenever the validation loss improves (atomically), `<out>.history.json` after every epoch and
`<out>.losses.png` at the end. A line of progress per epoch.
"""

from __future__ import annotations

if __package__ in (None, ""):  # run as a file: make the project importable without installing it
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import torch

from agent.policy.checkpoint import save_checkpoint
from agent.policy.config import default_config
from agent.policy.dataset import DatasetError, MissionData, load_mission
from agent.policy.files import write_json_atomically
from agent.policy.model import PolicyNet
from agent.policy.training import TrainConfig, graphs_from_missions, train


def load_missions(folder: Path, limit: int | None = None) -> list[MissionData]:
    files = sorted(folder.glob("mission-*.npz"))[:limit]
    if not files:
        raise DatasetError(f"{folder}: no mission-*.npz files (run launch/collect.py first)")
    missions = [load_mission(f) for f in files]
    keys = ("v_max", "a_max", "horizon", "sensing_range", "radius")
    first = {k: missions[0].meta[k] for k in keys}
    for f, m in zip(files, missions, strict=True):
        if {k: m.meta[k] for k in keys} != first:
            raise DatasetError(f"{f}: limits differ from {files[0].name}'s: {first}")
    return missions


def plot_history(history: list[dict[str, Any]], path: Path) -> None:
    """Train and validation loss terms per epoch, one panel per term (log scale where positive)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terms = [t for t in ("total", "trajectory", "collision", "dmon") if t in history[0]["train"]]
    fig, axes = plt.subplots(1, len(terms), figsize=(4 * len(terms), 3.2), squeeze=False)
    epochs = [row["epoch"] for row in history]
    for ax, term in zip(axes[0], terms, strict=True):
        values = [row["train"][term] for row in history]
        ax.plot(epochs, values, label="train")
        if "validation" in history[0]:
            values += [row["validation"][term] for row in history]
            ax.plot(epochs, [row["validation"][term] for row in history], label="validation")
        qp_from = next((row["epoch"] for row in history if row["qp"]), None)
        if qp_from is not None:
            ax.axvline(qp_from, color="grey", linestyle=":", label="QP layer on")
        ax.set_title(term)
        ax.set_xlabel("epoch")
        if min(values) > 0:  # DMoN's spectral term is negative
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    defaults = TrainConfig()
    parser = argparse.ArgumentParser(prog="launch/train.py", description=__doc__)
    parser.add_argument("--data", type=Path, required=True, help="folder of mission-*.npz files")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint path (.pt)")
    parser.add_argument("--epochs", type=int, default=defaults.epochs)
    parser.add_argument("--qp-after", type=int, default=defaults.qp_after, help="epochs before the QP layer")
    parser.add_argument("--batch", type=int, default=defaults.batch_graphs, help="graphs (ticks) per batch")
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--missions", type=int, default=None, help="use only the first N mission files")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = parser.parse_args(argv)
    try:
        config = TrainConfig(
            epochs=args.epochs, qp_after=args.qp_after, lr=args.lr, batch_graphs=args.batch, seed=args.seed
        )
        missions = load_missions(args.data, args.missions)
    except (DatasetError, ValueError) as err:
        print(f"train: {err}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    meta = missions[0].meta
    policy_config = default_config().replace(
        v_max=tuple(meta["v_max"]),
        a_max=tuple(meta["a_max"]),
        horizon=meta["horizon"],
        R=meta["sensing_range"],
    )
    start = time.perf_counter()
    graphs = graphs_from_missions(missions, policy_config)
    print(
        f"train: {len(missions)} missions, {int(graphs.agent_mask.sum())} samples in {len(graphs)} graphs"
        f" (loaded in {time.perf_counter() - start:.0f} s)",
        flush=True,
    )
    torch.manual_seed(config.seed)
    model = PolicyNet(policy_config)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    history_path = args.out.with_suffix(".history.json")
    history: list[dict[str, Any]] = []

    def on_best(epoch: int, row: dict[str, Any]) -> None:
        save_checkpoint(
            args.out,
            model,
            meta={
                "epoch": epoch,
                "data": args.data.name,
                "missions": [m.meta["seed"] for m in missions],
                "scenario": meta["scenario"],
                "losses": row,
            },
        )

    def progress(epoch: int, row: dict[str, Any]) -> None:
        history.append(row)
        write_json_atomically(history_path, history, indent=1)
        val = row.get("validation", {})
        print(
            f"train: epoch {epoch + 1}/{config.epochs}{' (QP)' if row['qp'] else ''}"
            f" train {row['train']['total']:.4f} (q {row['train']['trajectory']:.4f})"
            f" validation {val.get('total', float('nan')):.4f} (q {val.get('trajectory', float('nan')):.4f})"
            f" {row['wall_s']:.1f} s",
            flush=True,
        )

    final = train(model, graphs, config, progress=progress, on_best=on_best)
    write_json_atomically(history_path, final, indent=1)
    plot_history(final, args.out.with_suffix(".losses.png"))
    test = final[-1].get("test")
    if test:
        print(f"train: test (last epoch's model) total {test['total']:.4f}, q {test['trajectory']:.4f}")
    print(f"train: checkpoint {args.out} (best validation), history {history_path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
