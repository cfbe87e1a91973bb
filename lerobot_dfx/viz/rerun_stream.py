"""Stream DF-ExpEnse exploration to Rerun: candidate scores, the chosen candidate, candidate action paths, executed
actions, episode ends and training curves, on an `env_steps` timeline (see docs/rerun.md).

Entity layout (n: fleet agent, m: candidate; BC-SR candidates are the first p):

    fleet/agent_{n}/candidates/{m}/{v,d,v_bar,d_bar,e}   Scalars, one point per logged decision of the agent
    fleet/agent_{n}/chosen, fleet/agent_{n}/chosen_bcsr  Scalars: index of the executed candidate, 1 if it is BC-SR
    fleet/agent_{n}/paths                                LineStrips3D: every candidate chunk as a path (chosen: wide,
                                                         green; BC-SR: orange; actor: blue) and Points3D: the end
                                                         effector where they start; spatial tasks only
    fleet/agent_{n}/chunk_plot                           LineStrips2D: candidate chunks as (step, action) curves,
                                                         tasks without an end-effector position
    fleet/agent_{n}/scene/*                              task geometry (TwoRoute: walls, closed door, goal)
    fleet/agent_{n}/action                               Scalars: the executed env action (one series per dim)
    episodes/return, episodes/success, episodes/log      Scalars and TextLog, one row per finished episode
    train/{name}                                         Scalars: the MetricsLog rows (losses, eval success, ...)
    camera/{name}                                        Image: agent 0's first camera, if the task has cameras
    eval/...                                             the same for `lerobot-dfx eval` (timeline `eval_step`)

Scalars are buffered and sent as columns every `flush_s` seconds (one call per entity, not one per value): Rerun's
per-call cost, not the data, is what slows collection down. Nothing is imported or initialised when mode='off':
every method returns at once.

A viewer that cannot be reached never stops a run: mode='connect' checks the address at the start and gives the
connection `timeout_s` (nothing answering: a warning, and the run goes on without the stream), and `close()` gives
the viewer `timeout_s` to take the stream's tail (then a warning: the tail may be lost). rerun-sdk 0.41 would
otherwise wait forever: its gRPC client gives up on an address it could not reach within 5 s yet keeps queueing,
blocks logging once its queue is full, and its connect / flush / disconnect / at-exit shutdown can wait on a
viewer that takes the TCP connection but never answers.
"""

from __future__ import annotations

import atexit
import logging
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

from lerobot_dfx.validation import (
    FieldError,
    at_least,
    non_empty,
    non_negative,
    not_a_folder,
    positive,
    recheck,
    require,
)

log = logging.getLogger(__name__)

MODES = ("off", "spawn", "connect", "save")
TERMS = ("v", "d", "v_bar", "d_bar", "e")
DEFAULT_ADDRESS = "rerun+http://127.0.0.1:9876/proxy"  # Rerun's local gRPC proxy (what `rerun` listens on)
GRPC_SCHEMES = ("rerun", "rerun+http", "rerun+https")  # what rerun-sdk's connect_grpc accepts (path: /proxy)
TIMELINE = "env_steps"

# How an env action moves the end effector in one control step, per task family (for drawing candidate paths):
# robosuite's OSC_POSE controller maps a position action in [-1, 1] to a delta of up to 0.05 m (its default
# output_max); TwoRoute's action is a velocity (max_speed m/s) held for one 20 Hz control step.
OSC_POSITION_SCALE = 0.05

CHOSEN_COLOR = (40, 200, 80)
BCSR_COLOR = (255, 150, 30)
ACTOR_COLOR = (90, 130, 220)
# The MetricsLog rows in [0, 1], drawn apart from the losses; the counters and confidence bounds are left out of the
# training view (still in the recording): hundreds of decisions on one axis flatten every loss to a line at 0.
TRAIN_RATES = ("eval_success_rate", "eval_stochastic_success_rate", "eval_deterministic_success_rate",
               "train_success_rate", "bcsr_win_rate")
TRAIN_OFF_SCALE = ("decisions", "train_episodes", "updates", "wall_s", "norm_set_mean", "env_faults",
                   *[f"eval{mode}_{key}" for mode in ("", "_stochastic", "_deterministic")
                     for key in ("env_faults", "success_lo", "success_hi", "return")])
# M of the blueprint when the caller does not say (ExplorationConfig's default).
DEFAULT_CANDIDATES = 3


def _grpc_url(address: str) -> bool:
    """rerun-sdk's rule for a connect_grpc URL (else it raises at the start of the run)."""
    try:
        url = urlsplit(address)
        url.port  # noqa: B018 (raises ValueError on a bad port)
    except ValueError:
        return False
    return url.scheme in GRPC_SCHEMES and bool(url.hostname) and url.path == "/proxy"


def unreachable(address: str, timeout: float) -> str | None:
    """Why nothing answers at a viewer's gRPC address (connection refused, timed out, unknown host), or None: a TCP
    connection was made (or the URL names no port: rerun's own default is not guessed here)."""
    url = urlsplit(address)
    if url.port is None:
        return None
    try:
        socket.create_connection((url.hostname, url.port), timeout=timeout).close()
    except OSError as err:
        return str(err) or type(err).__name__
    return None


def _host(x):
    """A tensor of the learner (on --device) on the host for numpy; anything else as it is."""
    return x.cpu() if hasattr(x, "cpu") else x


@dataclass
class RerunConfig:
    # Where the stream goes: 'off' (nothing is logged, Rerun is not even imported), 'spawn' (start a local viewer),
    # 'connect' (a running viewer or server at `address`) or 'save' (an .rrd file at `path`, open it with `rerun`).
    mode: str = "off"
    # gRPC address of the viewer for mode='connect' (Rerun's local default).
    address: str = DEFAULT_ADDRESS
    # The .rrd file of mode='save' (default: <run dir>/exploration.rrd; for eval next to the JSON report).
    path: str = ""
    # Log every this many-th decision round of the fleet (and the env steps of its chunks); 1 logs all. The default
    # keeps the collection overhead under 10% on the built-in task (docs/benchmarks.md).
    every: int = 5
    # Log the first this many agents of the fleet (0: all of them).
    max_agents: int = 4
    # Scalars (scores, chosen candidates, executed actions) are buffered and sent in columns every this many
    # seconds (and at the end): one Rerun call per entity instead of one per value. 0: at every logged round.
    flush_s: float = 2.0
    # The most seconds the stream waits on a viewer ('connect', 'spawn'): for `address` to answer at the start
    # ('connect'; else a warning and the run goes on without the stream) and for the viewer to take the stream's
    # tail at the end (else a warning: the tail may be lost). A file ('save') is always written to its end.
    timeout_s: float = 5.0

    def __post_init__(self):
        if self.mode not in MODES:
            raise FieldError("mode", self.mode, "one of " + ", ".join(MODES),
                             text=f"mode must be one of {', '.join(MODES)}; got {self.mode!r}")
        if not (isinstance(self.every, int) and self.every >= 1):
            raise FieldError("every", self.every, "an integer >= 1", text=f"every must be >= 1, got {self.every}")
        at_least(self, "max_agents", 0)  # 0: all agents
        non_negative(self, "flush_s")
        positive(self, "timeout_s")  # 0 would drop the tail even of a viewer that is there
        if self.mode == "connect":
            non_empty(self, "address")
            require(self, "address", _grpc_url(self.address), "a Rerun gRPC URL such as " + DEFAULT_ADDRESS)
        not_a_folder(self, "path")

    def validate(self) -> None:
        """Re-check a config changed after it was made (one that parsed was checked by __post_init__)."""
        recheck(self, "rerun.")

    @property
    def enabled(self) -> bool:
        return self.mode != "off"


def path_model(task: str | None, env_kwargs: dict | None = None) -> tuple[str, float]:
    """How candidate chunks are drawn for a task: ('osc', m per unit action), ('planar', ...) or ('series', 0)."""
    if task is None:
        return "series", 0.0
    if task == "two_route":
        from lerobot_dfx.envs.two_route import TwoRouteConfig

        known = {k: v for k, v in (env_kwargs or {}).items() if k in TwoRouteConfig.__dataclass_fields__}
        cfg = TwoRouteConfig(**known)
        return "planar", cfg.max_speed * cfg.frame_skip * 0.01  # 10 ms physics steps
    from lerobot_dfx.envs import TASKS

    spec = TASKS.get(task)
    if spec is not None and spec.family in ("robomimic", "bimanual"):
        return "osc", OSC_POSITION_SCALE
    return "series", 0.0


def exploration_blueprint(n_agents: int, kind: str = "planar", cameras: tuple[str, ...] = (), section: str = "fleet",
                          candidates: int = DEFAULT_CANDIDATES):
    """The viewer layout: candidate paths (or chunk plots) per agent and the camera | candidate scores, chosen
    candidate, executed actions | training curves, episodes, episode log. section='eval': executed chunks per env
    | episode results. candidates: M, the candidates per agent whose scores the score views list."""
    import rerun.blueprint as rrb

    agents = range(max(1, n_agents))
    if section == "eval":
        views = [rrb.Spatial3DView(origin=f"eval/agent_{n}", name=f"env {n} executed chunks") for n in agents]
        if kind == "series":
            views = [rrb.TimeSeriesView(origin=f"eval/agent_{n}", name=f"env {n} first action of each chunk")
                     for n in agents]
        return rrb.Blueprint(rrb.Horizontal(
            rrb.Grid(*views, name="executed chunks"),
            rrb.Vertical(rrb.TimeSeriesView(origin="eval/episodes", name="episodes",
                                            contents=["$origin/return", "$origin/success_rate"]),
                         rrb.TextLogView(origin="eval/episodes/log", name="episode log")),
            column_shares=[2, 1]), collapse_panels=True)
    if kind == "series":
        paths = [rrb.Spatial2DView(origin=f"fleet/agent_{n}/chunk_plot", name=f"agent {n} candidate chunks")
                 for n in agents]
    else:
        paths = [rrb.Spatial3DView(origin=f"fleet/agent_{n}", name=f"agent {n} candidate paths",
                                   contents=["$origin/paths", "$origin/scene/**"]) for n in agents]
    left = [rrb.Grid(*paths, name="candidate paths")]
    left += [rrb.Spatial2DView(origin=f"camera/{cam}", name=cam) for cam in cameras[:1]]
    # Rerun's view contents take whole paths or a trailing /** only (a `*` inside a path matches nothing), so every
    # agent's (and candidate's) entity is listed.
    per_agent = lambda *names: [f"$origin/agent_{n}/{name}" for n in agents for name in names]  # noqa: E731
    scores = rrb.Tabs(*[
        rrb.TimeSeriesView(origin="fleet", name=term,
                           contents=per_agent(*[f"candidates/{m}/{term}" for m in range(max(1, candidates))]))
        for term in ("e", "v_bar", "d_bar", "v", "d")
    ], name="candidate scores")
    middle = [scores,
              rrb.TimeSeriesView(origin="fleet", name="chosen candidate (index, BC-SR)",
                                 contents=per_agent("chosen", "chosen_bcsr")),
              rrb.TimeSeriesView(origin="fleet", name="executed actions", contents=per_agent("action"))]
    rates = [f"$origin/{key}" for key in TRAIN_RATES]
    right = [rrb.TimeSeriesView(origin="train", name="success rates", contents=rates),
             rrb.TimeSeriesView(origin="train", name="training",
                                contents=["$origin/**", *[f"-{r}" for r in rates],
                                          *[f"-$origin/{key}" for key in TRAIN_OFF_SCALE]]),
             rrb.TimeSeriesView(origin="episodes", name="episodes",
                                contents=["$origin/return", "$origin/success_rate"]),
             rrb.TextLogView(origin="episodes/log", name="episode log")]
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*middle), rrb.Vertical(*right),
                                        column_shares=[2, 2, 1.5]), collapse_panels=True)


def rrd_reader(path: str | Path):
    """Rerun's reader of an .rrd file: `rerun.chunk.RrdReader`, or the same class under `rerun.experimental` in the
    rerun-sdk 0.33 that `lerobot[viz]` (rerun-sdk<0.34) allows."""
    try:
        from rerun.chunk import RrdReader
    except ImportError:
        from rerun.experimental import RrdReader
    return RrdReader(path)


def load_scalars(path: str | Path, timeline: str = TIMELINE) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The temporal Scalars of an .rrd, read back with Rerun's reader: {entity: (times [T], values [T, k])}."""
    parts: dict[str, list] = {}
    for chunk in rrd_reader(path).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names or timeline not in batch.schema.names:
            continue
        times = np.asarray(batch.column(timeline).to_pylist(), dtype=np.int64)
        values = batch.column("Scalars:scalars").to_pylist()
        parts.setdefault(chunk.entity_path.lstrip("/"), []).extend(zip(times, values, strict=True))
    out = {}
    for entity, rows in parts.items():
        rows.sort(key=lambda r: r[0])
        width = max(len(v) for _, v in rows)
        out[entity] = (np.array([t for t, _ in rows]),
                       np.array([list(v) + [np.nan] * (width - len(v)) for _, v in rows], dtype=np.float64))
    return out


class RerunStream:
    """One Rerun recording of a run. Every `log_*` method is a no-op when the config's mode is 'off'."""

    def __init__(self, cfg: RerunConfig, run_dir: str | Path | None = None, task: str | None = None,
                 env_kwargs: dict | None = None, n_agents: int = 1, cameras: tuple[str, ...] = (),
                 application_id: str = "lerobot_dfx", recording_name: str | None = None, section: str = "fleet",
                 candidates: int = DEFAULT_CANDIDATES):
        cfg.validate()
        self.cfg = cfg
        self.enabled = cfg.enabled
        self.section = section  # 'fleet' (finetune's collector) or 'eval' (lerobot-dfx eval)
        self.candidates = candidates  # M: the blueprint lists each candidate's score entities
        self.rounds = 0  # decision rounds seen (logged or not)
        self.logged_rounds = 0
        self.active = False  # the latest decision round was logged: log the env steps of its chunks too
        self.episodes = 0
        self.successes = 0
        self.rec = None
        self.path: Path | None = None
        self._pending: dict[str, tuple[list, list]] = {}  # entity -> (env_steps, values) not yet sent
        self._last_flush = time.monotonic()
        self._layout: dict[int, tuple] = {}  # agent -> last TwoRoute layout drawn (goal, doors)
        if self.enabled and cfg.mode == "connect" and (why := unreachable(cfg.address, cfg.timeout_s)) is not None:
            # rerun-sdk would wait 5 s, give up on the address for good, then block the run once its queue is full
            self._off(why)
        if not self.enabled:
            return
        import rerun as rr  # only here: mode='off' never imports Rerun

        self.rr = rr
        self.kind, self.scale = path_model(task, env_kwargs)
        self.task = task
        self.n_agents = n_agents if cfg.max_agents == 0 else min(n_agents, cfg.max_agents)
        self.cameras = tuple(cameras)
        self.rec = rr.RecordingStream(application_id, make_default=False, make_thread_default=False)
        if recording_name:
            self.rec.send_recording_name(recording_name)
        blueprint = self.blueprint()
        if cfg.mode == "save":
            self.path = Path(cfg.path) if cfg.path else Path(run_dir or ".") / "exploration.rrd"
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(self.path, default_blueprint=blueprint)
        elif cfg.mode == "spawn":
            self.rec.spawn(default_blueprint=blueprint)
        elif not self._connect(blueprint):
            return
        self._log_static()

    def _connect(self, blueprint) -> bool:
        """connect_grpc, given `timeout_s`: False (a warning; the stream is off) if it did not return by then."""
        rec, address = self.rec, self.cfg.address
        done, err = _bounded(lambda: rec.connect_grpc(address, default_blueprint=blueprint), self.cfg.timeout_s)
        if not done or err is not None:
            self._off(err or f"it took the connection but did not answer within {self.cfg.timeout_s:g} s")
        return self.enabled

    def _off(self, why) -> None:
        log.warning("Rerun: no viewer answers at %s (%s); the run goes on without its Rerun stream. Start the viewer "
                    "first (`rerun`), or keep the stream in a file with --rerun.mode=save", self.cfg.address, why)
        self.enabled, self.rec = False, None

    # ---- layout -------------------------------------------------------------------------------------------------
    def blueprint(self):
        return exploration_blueprint(self.n_agents, self.kind, self.cameras, self.section, self.candidates)

    def _log_static(self) -> None:
        rr = self.rr
        for n in range(self.n_agents):
            if self.kind == "planar":  # TwoRoute's arena and wall (the doors are drawn per decision)
                from lerobot_dfx.envs.two_route import GAP_HALF_WIDTH, GAP_X

                g0, g1 = GAP_X - GAP_HALF_WIDTH, GAP_X + GAP_HALF_WIDTH
                arena = [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0], [-1, -1, 0]]
                wall = [[[-1, 0, 0], [-g1, 0, 0]], [[-g0, 0, 0], [g0, 0, 0]], [[g1, 0, 0], [1, 0, 0]]]
                self.rec.log(f"{self.section}/agent_{n}/scene/walls",
                             rr.LineStrips3D([arena, *wall], colors=(120, 120, 130), radii=0.01), static=True)
        self._styled_candidates = 0

    def _style_candidates(self, m: int, is_bcsr) -> None:
        rr = self.rr
        for n in range(self.n_agents):
            for c in range(m):
                color = BCSR_COLOR if bool(is_bcsr[c]) else ACTOR_COLOR
                kind = "BC-SR" if bool(is_bcsr[c]) else "actor"
                for term in TERMS:
                    self.rec.log(f"fleet/agent_{n}/candidates/{c}/{term}",
                                 rr.SeriesLines(names=f"agent {n} cand {c} ({kind}) {term}",
                                                colors=_shade(color, c, m)), static=True)
        self._styled_candidates = m

    # ---- fleet decisions --------------------------------------------------------------------------------------
    def should_log_round(self) -> bool:
        """Count one decision round; True for every `every`-th (the first included)."""
        if not self.enabled:
            return False
        log_it = self.rounds % self.cfg.every == 0
        self.rounds += 1
        self.logged_rounds += log_it
        self.active = log_it
        return log_it

    def log_decision(self, decision, env_steps: int, base=None, state=None, env_state=None) -> bool:
        """One decision round of the collector (a `Decision`); rate-limited by `every`. Returns whether it was logged.

        state: [n, D] `observation.state` of the deciding agents (the paths start at its end-effector position);
        env_state: [n, E] `observation.environment_state` (TwoRoute: goal and doors).
        """
        if not self.should_log_round():
            return False
        rec = self.rec
        rec.set_time(TIMELINE, sequence=int(env_steps))
        agents = np.asarray(decision.agents)
        m = int(decision.chunks.shape[1])
        is_bcsr = np.asarray(_host(decision.is_bcsr), dtype=bool)
        chosen = np.asarray(_host(decision.chosen))
        if self._styled_candidates != m:
            self._style_candidates(m, is_bcsr)
        terms = None
        if decision.terms is not None:
            terms = {t: getattr(decision.terms, t).detach().cpu().numpy() for t in TERMS}
        env_chunks = None
        if base is not None:
            env_chunks = np.asarray(base.to_env_action(decision.chunks).detach().cpu().numpy())
        for j, n in enumerate(agents):
            if n >= self.n_agents:
                continue
            prefix = f"fleet/agent_{n}"
            if terms is not None:
                for c in range(m):
                    for t in TERMS:
                        self._scalar(f"{prefix}/candidates/{c}/{t}", env_steps, float(terms[t][j, c]))
            self._scalar(f"{prefix}/chosen", env_steps, int(chosen[j]))
            self._scalar(f"{prefix}/chosen_bcsr", env_steps, float(is_bcsr[chosen[j]]))
            if env_chunks is not None:
                s = None if state is None else np.asarray(state[j], dtype=np.float64)
                es = None if env_state is None else np.asarray(env_state[j], dtype=np.float64)
                self._log_candidates(prefix, env_chunks[j], int(chosen[j]), is_bcsr, s, es,
                                     None if terms is None else terms["e"][j], int(n))
        self._maybe_flush()
        return True

    # ---- buffered scalars ----------------------------------------------------------------------------------------
    def _scalar(self, entity: str, env_steps: int, value) -> None:
        times, values = self._pending.setdefault(entity, ([], []))
        times.append(int(env_steps))
        values.append(value)

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.cfg.flush_s:
            self.flush()

    def flush(self) -> None:
        """Send the buffered scalars, one column per entity."""
        if self.rec is not None:
            self._send(self.rec, self._pending)
        self._pending = {}
        self._last_flush = time.monotonic()

    def _send(self, rec, pending: dict[str, tuple[list, list]]) -> None:
        rr = self.rr
        for entity, (times, values) in pending.items():
            rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, sequence=np.asarray(times, dtype=np.int64))],
                             columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))

    def _log_candidates(self, prefix, chunks: np.ndarray, chosen: int, is_bcsr, state, env_state, e,
                        agent: int) -> None:
        """Candidate chunks [M, T, A] of one agent as 3D paths from its end effector, or as (step, action) curves."""
        rr, rec = self.rr, self.rec
        m = chunks.shape[0]
        colors = [CHOSEN_COLOR if c == chosen else (BCSR_COLOR if is_bcsr[c] else ACTOR_COLOR) for c in range(m)]
        labels = [f"{c}{' BC-SR' if is_bcsr[c] else ''}{'' if e is None else f' e={e[c]:.2f}'}"
                  f"{' (chosen)' if c == chosen else ''}" for c in range(m)]
        paths = self.candidate_paths(chunks, state)
        if paths is not None:
            radii = [0.012 if c == chosen else 0.004 for c in range(m)]
            # The end effector as a point on the same entity: one call per agent and round.
            rec.log(f"{prefix}/paths", rr.LineStrips3D(paths, colors=colors, radii=radii, labels=labels),
                    rr.Points3D(paths[:1, 0], colors=(20, 20, 20), radii=0.02))
            if self.kind == "planar" and env_state is not None and len(env_state) >= 4:
                layout = tuple(np.round(env_state[:4], 3))
                if self._layout.get(agent) != layout:  # drawn again only when a new episode changed it
                    self._layout[agent] = layout
                    self._log_two_route_layout(prefix, env_state)
        else:
            t = np.arange(chunks.shape[1], dtype=np.float64)
            strips, strip_colors, strip_radii = [], [], []
            for c in range(m):
                for d in range(chunks.shape[2]):  # one row of the plot per action dim, 2.5 apart
                    strips.append(np.stack([t, -(chunks[c, :, d] + 2.5 * d)], axis=1))
                    strip_colors.append(colors[c])
                    strip_radii.append(0.06 if c == chosen else 0.02)
            rec.log(f"{prefix}/chunk_plot", rr.LineStrips2D(strips, colors=strip_colors, radii=strip_radii))

    def candidate_paths(self, chunks: np.ndarray, state) -> np.ndarray | None:
        """[M, T+1, 3] end-effector positions along each candidate chunk, or None for tasks without a position."""
        if self.kind == "series" or state is None:
            return None
        if self.kind == "osc":  # robot0_eef_pos + cumulative OSC position deltas
            start, deltas = state[:3], chunks[..., :3] * self.scale
        else:  # planar: (x, y, 0) + integrated velocity
            start = np.array([state[0], state[1], 0.0])
            deltas = np.concatenate([chunks[..., :2] * self.scale, np.zeros((*chunks.shape[:2], 1))], axis=-1)
        steps = np.concatenate([np.zeros((chunks.shape[0], 1, 3)), np.cumsum(deltas, axis=1)], axis=1)
        return start[None, None, :] + steps

    def _log_two_route_layout(self, prefix, env_state) -> None:
        from lerobot_dfx.envs.two_route import GAP_HALF_WIDTH, GAP_X

        rr = self.rr
        gx, gy, left_closed, right_closed = env_state[:4]
        doors = [[[side * GAP_X - GAP_HALF_WIDTH, 0, 0], [side * GAP_X + GAP_HALF_WIDTH, 0, 0]]
                 for side, closed in ((-1, left_closed), (1, right_closed)) if closed > 0.5]
        self.rec.log(f"{prefix}/scene/doors", rr.LineStrips3D(doors, colors=(200, 60, 50), radii=0.02))
        self.rec.log(f"{prefix}/scene/goal", rr.Points3D([[gx, gy, 0]], colors=(40, 170, 70), radii=0.1))

    # ---- env steps and episodes --------------------------------------------------------------------------------
    def log_step(self, env_steps: int, actions, obs: dict | None = None, frame=None) -> bool:
        """The executed env actions [N, A] (and agent 0's first camera or a rendered `frame`), on rounds logged."""
        if not (self.enabled and self.active):
            return False
        rr, rec = self.rr, self.rec
        actions = np.asarray(actions, dtype=np.float64)
        for n in range(min(self.n_agents, len(actions))):
            self._scalar(f"fleet/agent_{n}/action", env_steps, actions[n])
        if self.cameras or frame is not None:
            rec.set_time(TIMELINE, sequence=int(env_steps))
        if obs is not None:
            for cam in self.cameras[:1]:
                image = np.asarray(obs[f"observation.images.{cam}"][0])
                rec.log(f"camera/{cam}", rr.Image(_to_hwc_uint8(image)))
        if frame is not None:
            rec.log("camera/render", rr.Image(_to_hwc_uint8(np.asarray(frame))))
        return True

    def log_episode_end(self, env_steps: int, agent: int, success: bool, episode_return: float,
                        length: int | None = None, prefix: str = "episodes") -> None:
        """One finished episode (every one is logged: they are rare)."""
        if not self.enabled:
            return
        rr, rec = self.rr, self.rec
        self.episodes += 1
        self.successes += bool(success)
        rec.set_time(TIMELINE, sequence=int(env_steps))
        rec.log(f"{prefix}/return", rr.Scalars(float(episode_return)))
        rec.log(f"{prefix}/success", rr.Scalars(float(bool(success))))
        rec.log(f"{prefix}/success_rate", rr.Scalars(self.successes / self.episodes))
        text = f"agent {agent}: {'success' if success else 'failure'}, return {episode_return:.3f}"
        rec.log(f"{prefix}/log", rr.TextLog(text + ("" if length is None else f", {length} steps"),
                                            level="INFO" if success else "WARN"))

    # ---- training scalars --------------------------------------------------------------------------------------
    def log_scalars(self, row: dict, prefix: str = "train") -> None:
        """A MetricsLog row (numeric entries only) at its env_steps."""
        if not self.enabled:
            return
        rr, rec = self.rr, self.rec
        rec.set_time(TIMELINE, sequence=int(row.get("env_steps", 0)))
        for key, value in row.items():
            if key == "env_steps" or isinstance(value, bool) or not isinstance(value, (int, float)):
                continue
            if np.isfinite(value):
                rec.log(f"{prefix}/{key}", rr.Scalars(float(value)))

    # ---- evaluation ---------------------------------------------------------------------------------------------
    def wrap_policy(self, policy, obs_key: str = OBS_STATE):
        """A ChunkPolicy that logs every chunk it returns (rate-limited by `every`) under eval/ (`eval_step`)."""
        return policy if not self.enabled else _LoggingPolicy(self, policy, obs_key)

    def log_eval_results(self, results) -> None:
        """`rollout.run_episodes` results, one row per episode on the `eval_episode` timeline."""
        if not self.enabled:
            return
        rr, rec = self.rr, self.rec
        successes = 0
        for k, r in enumerate(results):
            successes += bool(r.success)
            rec.set_time("eval_episode", sequence=k)
            rec.log("eval/episodes/return", rr.Scalars(float(r.episode_return)))
            rec.log("eval/episodes/success", rr.Scalars(float(r.success)))
            rec.log("eval/episodes/success_rate", rr.Scalars(successes / (k + 1)))
            rec.log("eval/episodes/log", rr.TextLog(
                f"env {r.env_index}: {'success' if r.success else 'failure'}, return {r.episode_return:.3f}, "
                f"{r.length} steps", level="INFO" if r.success else "WARN"))

    def close(self) -> None:
        """Send what is buffered and end the recording: a file is written to its end; a viewer gets `timeout_s`."""
        if self.rec is None:
            return
        if self.cfg.mode == "save":  # a file takes it all; disconnect writes the footer
            self.flush()
            self.rec.flush()
            self.rec.disconnect()
        else:
            self._close_viewer()
        self.rec = None
        self.enabled = False

    def _close_viewer(self) -> None:
        """Hand the stream's tail to the viewer, given `timeout_s`; a warning if it did not take it by then."""
        rec, pending, timeout = self.rec, self._pending, self.cfg.timeout_s
        self._pending = {}

        def drain():
            self._send(rec, pending)
            try:
                rec.flush()  # no timeout_sec (rerun-sdk >= 0.26 only): _bounded is the bound
            finally:
                rec.disconnect()

        done, err = _bounded(drain, timeout)
        if not done or err is not None:
            where = self.cfg.address if self.cfg.mode == "connect" else "the viewer it spawned"
            log.warning("Rerun: the viewer at %s did not take the end of the stream within %g s (%s); its last "
                        "data may be missing there (--rerun.mode=save keeps a whole stream in an .rrd file)", where,
                        timeout, err or "no answer")


class _LoggingPolicy:
    def __init__(self, stream: RerunStream, policy, obs_key: str):
        self.stream, self.policy, self.obs_key = stream, policy, obs_key
        self.n_obs_steps = policy.n_obs_steps
        self.calls = 0

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def act(self, observation):
        chunks = self.policy.act(observation)
        stream = self.stream
        if self.calls % stream.cfg.every == 0:
            rr, rec = stream.rr, stream.rec
            rec.set_time("eval_step", sequence=self.calls)
            state = observation.get(self.obs_key)
            for j in range(min(len(chunks), max(1, stream.n_agents))):
                chunk = np.asarray(chunks[j], dtype=np.float64)
                s = None if state is None else np.asarray(state[j, -1], dtype=np.float64)
                paths = stream.candidate_paths(chunk[None], s)
                if paths is not None:
                    rec.log(f"eval/agent_{j}/paths", rr.LineStrips3D(paths, colors=CHOSEN_COLOR, radii=0.01),
                            rr.Points3D(paths[:1, 0], colors=(20, 20, 20), radii=0.02))
                rec.log(f"eval/agent_{j}/chunk_action", rr.Scalars(chunk[0]))
        self.calls += 1
        return chunks


def attach_collector(stream: RerunStream, collector) -> None:
    """Stream a FleetCollector's decisions, executed actions and episode ends (sets its on_decision / on_step)."""
    if not stream.enabled:
        return
    from lerobot_dfx.rl.rollout import final_info_value

    def on_decision(decision):
        hist = collector.history.get()
        last = lambda key: hist[key][decision.agents, -1] if key in hist else None  # noqa: E731
        stream.log_decision(decision, collector.stats.env_steps, collector.base, state=last(OBS_STATE),
                            env_state=last(OBS_ENV_STATE))

    def on_step(actions, obs, reward, terminated, truncated, info):
        steps = collector.stats.env_steps
        stream.log_step(steps, actions, obs)
        for i in np.flatnonzero(np.asarray(terminated) | np.asarray(truncated)):
            success = bool(final_info_value(info, "is_success", i, default=terminated[i]))
            stream.log_episode_end(steps, int(i), success, float(collector.episode_return[i]))

    collector.on_decision = on_decision
    collector.on_step = on_step


_LEFT_BEHIND: list[threading.Thread] = []  # rerun-sdk calls given up on, maybe still waiting on their viewer


def _bounded(call, timeout: float) -> tuple[bool, RuntimeError | None]:
    """Run a rerun-sdk call that may wait on a viewer in a daemon thread, for at most `timeout` s: (whether it
    returned, the RuntimeError it raised: rerun's gRPC client gave up on the viewer). Such a call cannot be
    interrupted: one still waiting is left behind, holding its recording."""
    errors: list[RuntimeError] = []

    def run():
        try:
            call()
        except RuntimeError as err:
            errors.append(err)

    worker = threading.Thread(target=run, name="rerun-wait", daemon=True)
    worker.start()
    worker.join(timeout)
    if waiting := worker.is_alive():
        _leave_behind(worker)
    return not waiting, (errors[0] if errors else None)


def _leave_behind(worker: threading.Thread) -> None:
    """rerun-sdk's at-exit shutdown waits on every sink, on a stuck one forever: skip it at exit while a given-up
    call still waits (registered after Rerun's own hook, which atexit then runs later)."""
    if not _LEFT_BEHIND:
        atexit.register(_skip_rerun_shutdown_if_stuck)
    _LEFT_BEHIND.append(worker)


def _skip_rerun_shutdown_if_stuck() -> None:
    if any(worker.is_alive() for worker in _LEFT_BEHIND):
        import rerun

        rerun.unregister_shutdown()


def _shade(color, c: int, m: int) -> tuple[int, int, int]:
    """Distinguishable shades of one colour for the M candidates."""
    f = 0.6 + 0.4 * (c / max(1, m - 1))
    return tuple(int(min(255, x * f)) for x in color)


def _to_hwc_uint8(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3 and image.shape[0] in (1, 3, 4) and image.shape[-1] not in (1, 3, 4):
        image = image.transpose(1, 2, 0)  # LeRobot's [C, H, W]
    if image.dtype != np.uint8:
        image = (np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)
    return np.ascontiguousarray(image)
