"""A matplotlib stand-in for a screenshot of the Rerun viewer: the exploration recording's blueprint layout
(candidate paths per agent | candidate scores, chosen candidate, executed actions | training, episodes, episode log)
drawn from a saved .rrd, read back with Rerun's own reader. The viewer itself needs a display (or a browser for its
web build), which headless machines lack.

    .venv/bin/python scripts/render_rerun_layout.py RUN_DIR/exploration.rrd [--out docs/images/rerun_layout.png]
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_dfx.viz import load_scalars  # noqa: E402


def read_spatial(path):
    """{entity: [(env_steps, {column: value})]} of the temporal LineStrips3D/Points3D/TextLog rows."""
    from rerun.chunk import RrdReader

    rows, static = defaultdict(list), defaultdict(dict)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n.split(":")[0] in ("LineStrips3D", "Points3D", "TextLog")]
        if not names:
            continue
        entity = chunk.entity_path.lstrip("/")
        cols = {n: batch.column(n).to_pylist() for n in names}
        if chunk.is_static:
            static[entity].update({n: v[-1] for n, v in cols.items()})
            continue
        times = batch.column("env_steps").to_pylist() if "env_steps" in batch.schema.names else [0] * batch.num_rows
        for i, t in enumerate(times):
            rows[entity].append((t, {n: v[i] for n, v in cols.items()}))
    for entity in rows:
        rows[entity].sort(key=lambda r: r[0])
    return rows, static


def rgb(c):
    c = int(c)
    return ((c >> 24) & 255) / 255, ((c >> 16) & 255) / 255, ((c >> 8) & 255) / 255


def latest(rows, t):
    before = [r for r in rows if r[0] <= t]
    return before[-1][1] if before else None


STYLE = dict(color="#d0d0d0", fontsize=9)


def panel(ax, title):
    """A dark panel with a title, like the viewer's."""
    ax.set_facecolor("#24272c")
    ax.set_title(title, loc="left", **STYLE)
    ax.tick_params(colors="#a0a0a0", labelsize=7)
    for s in ax.spines.values():
        s.set_color("#40444a")
    return ax


def draw_candidate_paths(fig, grid, panel, ctx):
    """The 2x2 grid of agents' candidate paths (top-down: TwoRoute is planar)."""
    agents, scalars, spatial, static, t_cursor = (ctx[k] for k in ("agents", "scalars", "spatial", "static", "t_cursor"))
    # Left: candidate paths, a 2x2 grid of 3D views (top-down here: TwoRoute is planar).
    cells = [grid[0:1, 0], grid[0:1, 1], grid[1:2, 0], grid[1:2, 1]]
    for cell, n in zip(cells, agents, strict=False):
        ax = panel(fig.add_subplot(cell), f"agent {n} candidate paths")
        prefix = f"fleet/agent_{n}"
        for entity, cols in static.items():
            if entity.startswith(f"{prefix}/scene/"):
                for strip in cols.get("LineStrips3D:strips") or []:
                    s = np.asarray(strip)
                    ax.plot(s[:, 0], s[:, 1], color="#8a8a95", lw=1.2)
        for part in ("doors", "goal"):
            row = latest(spatial.get(f"{prefix}/scene/{part}", []), t_cursor)
            if row and row.get("LineStrips3D:strips"):
                for strip in row["LineStrips3D:strips"]:
                    s = np.asarray(strip)
                    ax.plot(s[:, 0], s[:, 1], color=(0.8, 0.25, 0.2), lw=4)
            if row and row.get("Points3D:positions"):
                g = np.asarray(row["Points3D:positions"])
                ax.scatter(g[:, 0], g[:, 1], s=160, color=(0.16, 0.67, 0.27), alpha=0.7)
        row = latest(spatial[f"{prefix}/paths"], t_cursor)
        strips = [np.asarray(s) for s in row["LineStrips3D:strips"]]
        colors = row.get("LineStrips3D:colors") or [0xFFFFFFFF] * len(strips)
        radii = row.get("LineStrips3D:radii") or [0.005] * len(strips)
        labels = row.get("LineStrips3D:labels") or [""] * len(strips)
        for s, c, r, label in sorted(zip(strips, colors, radii, labels, strict=False), key=lambda z: z[2]):
            ax.plot(s[:, 0], s[:, 1], color=rgb(c), lw=1 + 250 * r, label=label, solid_capstyle="round")
        if row.get("Points3D:positions"):
            p = np.asarray(row["Points3D:positions"])
            ax.scatter(p[:, 0], p[:, 1], color="white", s=25, zorder=5)
        ax.set_xlim(-1.05, 1.05)
        ax.set_ylim(-1.05, 1.05)
        ax.set_aspect("equal")
        leg = ax.legend(fontsize=6, loc="lower left", facecolor="#24272c", edgecolor="#40444a", labelcolor="#d0d0d0")
        leg.set_alpha(0.9)



def draw_agent0_scores(fig, grid, panel, ctx):
    """The latest candidates' e over time for agent 0 (the time cursor is the red line)."""
    agents, scalars, spatial, static, t_cursor = (ctx[k] for k in ("agents", "scalars", "spatial", "static", "t_cursor"))
    # Left bottom: the latest candidates' e over time for agent 0 (the time panel's cursor is the red line).
    ax = panel(fig.add_subplot(grid[2, 0:2]), "candidate scores: e (tab; v_bar, d_bar, v, d alike)")
    for m in range(8):
        key = f"fleet/agent_{agents[0] if agents else 0}/candidates/{m}/e"
        if key in scalars:
            t, v = scalars[key]
            label = f"agent {agents[0] if agents else 0} cand {m}" + (" (BC-SR)" if m == 0 else "")
            ax.plot(t, v[:, 0], lw=1, label=label)
    ax.axvline(t_cursor, color="#e04040", lw=1)
    ax.legend(fontsize=6, facecolor="#24272c", edgecolor="#40444a", labelcolor="#d0d0d0")



def draw_fleet_panels(fig, grid, panel, ctx):
    """Scores of every agent, chosen candidates, executed actions."""
    agents, scalars, spatial, static, t_cursor = (ctx[k] for k in ("agents", "scalars", "spatial", "static", "t_cursor"))
    # Middle: chosen candidate, executed actions, scores of all agents.
    ax = panel(fig.add_subplot(grid[0, 3]), "candidate scores: e, every agent and candidate")
    for key in sorted(k for k in scalars if k.endswith("/e") and "/candidates/" in k):
        t, v = scalars[key]
        ax.plot(t, v[:, 0], lw=0.7, alpha=0.8)
    ax.axvline(t_cursor, color="#e04040", lw=1)
    ax = panel(fig.add_subplot(grid[1, 3]), "chosen candidate (index, BC-SR)")
    for n in agents:
        for name, ls in (("chosen", "-"), ("chosen_bcsr", ":")):
            key = f"fleet/agent_{n}/{name}"
            if key in scalars:
                t, v = scalars[key]
                ax.step(t, v[:, 0] + 0.04 * n, where="post", lw=0.9, ls=ls, label=f"agent {n} {name}")
    ax.axvline(t_cursor, color="#e04040", lw=1)
    ax.legend(fontsize=5, ncol=2, facecolor="#24272c", edgecolor="#40444a", labelcolor="#d0d0d0")
    ax = panel(fig.add_subplot(grid[2, 3]), "executed actions")
    for n in agents:
        key = f"fleet/agent_{n}/action"
        if key in scalars:
            t, v = scalars[key]
            for d in range(v.shape[1]):
                ax.plot(t, v[:, d], ".", ms=1.5, label=f"agent {n} a[{d}]")
    ax.axvline(t_cursor, color="#e04040", lw=1)



def draw_training_panels(fig, grid, panel, ctx):
    """Training curves, episodes and the episode log."""
    agents, scalars, spatial, static, t_cursor = (ctx[k] for k in ("agents", "scalars", "spatial", "static", "t_cursor"))
    # Right: training, episodes, episode log.
    ax = panel(fig.add_subplot(grid[0, 5]), "training")
    for key in ("train/eval_success_rate", "train/q_action_loss", "train/actor_loss", "train/temperature",
                "train/bcsr_win_rate"):
        if key in scalars:
            t, v = scalars[key]
            ax.plot(t, v[:, 0], marker="o", ms=3, lw=1, label=key.split("/", 1)[1])
    ax.legend(fontsize=6, facecolor="#24272c", edgecolor="#40444a", labelcolor="#d0d0d0")
    ax = panel(fig.add_subplot(grid[1, 5]), "episodes")
    for key in ("episodes/return", "episodes/success_rate"):
        if key in scalars:
            t, v = scalars[key]
            ax.plot(t, v[:, 0], ".-" if "rate" in key else ".", ms=3, lw=1, label=key.split("/", 1)[1])
    ax.legend(fontsize=6, facecolor="#24272c", edgecolor="#40444a", labelcolor="#d0d0d0")
    ax = panel(fig.add_subplot(grid[2, 5]), "episode log")
    ax.set_xticks([])
    ax.set_yticks([])
    log = spatial.get("episodes/log", [])[-9:]
    for i, (t, cols) in enumerate(log):
        text = cols.get("TextLog:text") or ""
        text = text[0] if isinstance(text, list) else text
        ok = "success" in text and "failure" not in text
        ax.text(0.02, 0.92 - i * 0.105, f"{t:>6}  {text}", transform=ax.transAxes, fontsize=7, family="monospace",
                color="#8fd18f" if ok else "#e0b060")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rrd")
    parser.add_argument("--out", default="docs/images/rerun_layout.png")
    parser.add_argument("--agents", type=int, default=4)
    args = parser.parse_args()
    scalars = load_scalars(args.rrd)
    spatial, static = read_spatial(args.rrd)
    agents = [n for n in range(args.agents) if f"fleet/agent_{n}/paths" in spatial]
    # The time cursor: the last logged decision round of agent 0.
    t_cursor = spatial[f"fleet/agent_{agents[0]}/paths"][-1][0] if agents else 0

    fig = plt.figure(figsize=(18, 9.5))
    fig.patch.set_facecolor("#1b1d21")
    grid = fig.add_gridspec(3, 7, width_ratios=[1, 1, 0.12, 1.6, 0.12, 1.4, 0.05], hspace=0.45, wspace=0.25,
                            left=0.03, right=0.99, top=0.93, bottom=0.06)

    ctx = dict(agents=agents, scalars=scalars, spatial=spatial, static=static, t_cursor=t_cursor)
    for draw in (draw_candidate_paths, draw_agent0_scores, draw_fleet_panels, draw_training_panels):
        draw(fig, grid, panel, ctx)
    fig.suptitle(f"Rerun exploration layout (matplotlib rendering of {Path(args.rrd).name}; cursor at env step "
                 f"{t_cursor})", color="#e0e0e0", fontsize=11)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100, facecolor=fig.get_facecolor())
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
