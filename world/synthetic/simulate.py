"""Closed-loop simulation of one log: ego expert + traffic + pedestrians at ``sim_hz``.

Keyframes are recorded at ``keyframe_hz`` (NAVSIM's 2 Hz) after a warm-up, so that traffic has
settled when the log starts. All randomness comes from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.ego import EgoPlan, make_ego, plan_ego
from artemis.world.synthetic.roads import Network
from artemis.world.synthetic.traffic import (
    Follower,
    Pedestrian,
    Signals,
    StaticObject,
    conflict_sets,
    crosswalk_gaps,
    idm,
    obstacles_on_path,
    spawn_pedestrians,
    spawn_static,
    spawn_traffic,
    stop_setbacks,
)

PEDESTRIAN_SIZE = (0.6, 0.6, 1.75)


@dataclass
class Agent:
    """One annotated object at one keyframe, in global coordinates (box centre)."""

    key: str
    name: str
    box: tuple[float, float, float, float, float, float, float]
    velocity: tuple[float, float]
    color: tuple[int, int, int]


@dataclass
class Keyframe:
    t: float
    ego_pose: tuple[float, float, float]
    ego_center: tuple[float, float, float]
    ego_s: float
    speed: float
    accel: float
    lateral_accel: float
    yaw_rate: float
    agents: list[Agent]
    lights: list[tuple[int, bool]]


@dataclass
class SimResult:
    net: Network
    plan: EgoPlan
    keyframes: list[Keyframe]
    scenery: list[StaticObject] = field(default_factory=list)


def spawn_buildings(
    net: Network, rng: np.random.Generator, per_100m: tuple[float, float]
) -> list[StaticObject]:
    """Box buildings behind the walkways, clear of every road, walkway and car park."""
    import shapely

    blocked = shapely.union_all(
        list(net.road_segments.values())
        + list(net.walkways.values())
        + list(net.intersections.values())
        + list(net.carparks.values())
    ).buffer(2.0)
    out: list[StaticObject] = []
    for path in net.walk_paths:
        s_tab = geo.arc_length(path)
        n = int(rng.uniform(*per_100m) * s_tab[-1] / 100.0)
        for s in np.sort(rng.uniform(15.0, max(s_tab[-1] - 5.0, 16.0), size=n)):
            depth, length, height = rng.uniform(8, 16), rng.uniform(8, 22), rng.uniform(5, 28)
            p = geo.interpolate(path, s_tab, s)
            h = float(np.interp(s, s_tab, np.unwrap(geo.headings(path))))
            i = min(int(np.searchsorted(s_tab, s)), len(path) - 1)
            side = 1.0 if i % 2 == 0 else -1.0
            for sign in (side, -side):
                c = p + sign * (depth / 2 + 4.0) * np.array([-np.sin(h), np.cos(h)])
                from artemis.world.synthetic.traffic import _footprint

                fp = _footprint(float(c[0]), float(c[1]), h, float(length), float(depth))
                if not fp.intersects(blocked) and not any(
                    fp.intersects(_footprint(o.x, o.y, o.yaw, o.length, o.width)) for o in out
                ):
                    tone = rng.uniform(0.55, 1.0)
                    base = np.array(
                        [(190, 170, 150), (160, 160, 170), (200, 190, 170), (140, 120, 110)][
                            int(rng.integers(4))
                        ]
                    )
                    color = tuple(int(v) for v in base * tone)
                    out.append(
                        StaticObject(
                            "building",
                            float(c[0]),
                            float(c[1]),
                            h,
                            float(length),
                            float(depth),
                            float(height),
                            color,
                        )
                    )
                    break
    return out


def simulate_log(
    net: Network, config: WorldConfig, n_frames: int, rng: np.random.Generator
) -> SimResult:
    """Run the world and return the keyframes (2 Hz) of one log."""
    sim = WorldSimulation(net, config, n_frames, rng)
    warm = round(config.warmup_s * config.sim_hz)
    n_steps = warm + (n_frames - 1) * config.steps_per_frame + 1
    keyframes: list[Keyframe] = []
    for step in range(n_steps):
        record = step >= warm and (step - warm) % config.steps_per_frame == 0
        keyframe = sim.step((step - warm) * sim.dt, record)
        if keyframe is not None:
            keyframes.append(keyframe)
    return SimResult(net, sim.plan, keyframes, sim.scenery)


class WorldSimulation:
    """One log's world in motion: the ego and traffic (IDM followers), pedestrians, static
    objects and signals, with what each vehicle's path meets; ``step`` advances it one tick.
    Everything random is drawn, in a fixed order, when it is set up."""

    def __init__(
        self, net: Network, config: WorldConfig, n_frames: int, rng: np.random.Generator
    ) -> None:
        tc, ec = config.traffic, config.ego
        self.net, self.tc, self.ec = net, tc, ec
        self.dt = 1.0 / config.sim_hz
        self.plan = plan_ego(net, ec, rng, config.mix.turns)
        limit0 = net.lanes[int(self.plan.lane_at[0])].speed_limit
        self.ego = ego = make_ego(self.plan, ec, limit0, rng)
        duration = (n_frames - 1) / config.keyframe_hz + config.warmup_s
        path = self.plan.path
        traffic = spawn_traffic(
            net, tc, rng, 0, path[:40], path, path_length=25.0 * duration + 100.0
        )
        self.peds = spawn_pedestrians(net, tc, rng)
        self.statics = spawn_static(net, tc, rng)
        self.scenery = spawn_buildings(net, rng, tc.buildings_per_100m)
        self.signals = Signals(net, tc, rng)
        self.conflicts = conflict_sets(net)
        self.crossings: dict[tuple[int, int], tuple[float, float] | None] = {}
        self.crosswalk_setback = config.road.crosswalk_width / 2 + 1.0
        self.vehicles = [ego, *traffic]
        self._index_paths()
        ego_v = np.minimum(self.limits[ego.index] * ego.desired_factor, self.curve_v[ego.index])
        _align_ego_signal(ego, self.entries[ego.index], self.signals, ego_v, config, rng)
        self.static_rows = np.array(
            [[o.x, o.y, o.yaw, 0.0, o.length, o.width] for o in self.statics]
        ).reshape(-1, 6)

    def _index_paths(self) -> None:
        """Per vehicle: its connector entries and junction spans along its path, and the speed
        limit and comfortable curve speed at every path point."""
        net, vehicles = self.net, self.vehicles
        setbacks = stop_setbacks(net)
        self.entries = {f.index: f.connector_entries(net, setbacks) for f in vehicles}
        self.junctions = {
            f.index: [
                (s_c, s_c + net.lanes[c].length, s_stop) for s_c, c, s_stop in self.entries[f.index]
            ]
            for f in vehicles
        }
        self.limits = {
            f.index: np.array([net.lanes[int(lid)].speed_limit for lid in f.lane_at])
            for f in vehicles
        }
        self.curve_v = {
            f.index: np.sqrt(
                (self.ec.max_lateral_accel if f is self.ego else self.tc.max_lateral_accel)
                / np.maximum(np.abs(f.kappa_at), 1e-4)
            )
            for f in vehicles
        }

    def step(self, t: float, record: bool) -> Keyframe | None:
        """Advance every agent by ``dt`` from time ``t``; the keyframe at ``t`` if ``record``."""
        alive = [f for f in self.vehicles if f.alive]
        rows = np.array([[*f.pose(), f.v, f.length, f.width] for f in alive])
        ped_rows = np.array(
            [[*p.pose(), p.v, PEDESTRIAN_SIZE[0], PEDESTRIAN_SIZE[1]] for p in self.peds]
        ).reshape(-1, 6)
        occupied = self._occupied(alive)
        keyframe = None
        if record:
            keyframe = _keyframe(
                t,
                self.ego,
                alive,
                self.peds,
                self.statics,
                self.signals,
                self.tc.annotation_range_m,
                self.ec.rear_axle_to_center,
            )
        accel = {}
        for k, f in enumerate(alive):
            others = np.concatenate([np.delete(rows, k, axis=0), ped_rows, self.static_rows])
            accel[f.index] = self._acceleration(f, others, alive, occupied, t)
        self._advance(alive, accel)
        _step_pedestrians(self.peds, self.ego, t, self.dt)
        return keyframe

    def _occupied(self, alive: list[Follower]) -> dict[int, list[tuple[int, float]]]:
        """Connector → (vehicle index, its rear's distance past the entry) of every vehicle
        on it."""
        occupied: dict[int, list[tuple[int, float]]] = {}
        for f in alive:
            rear = f.s - f.length / 2
            for s_entry, c, _ in self.entries[f.index]:
                if s_entry < f.s + f.length / 2 and rear < s_entry + self.net.lanes[c].length:
                    occupied.setdefault(c, []).append((f.index, rear - s_entry))
        return occupied

    def _acceleration(
        self,
        f: Follower,
        others: np.ndarray,
        alive: list[Follower],
        occupied: dict[int, list[tuple[int, float]]],
        t: float,
    ) -> float:
        """IDM towards the desired speed, behind the nearest of every obstacle: leaders,
        pedestrians, static objects, crosswalks, a stop point, and the end of the ego's path."""
        tc, ec = self.tc, self.ec
        obs = obstacles_on_path(f, others, tc.lookahead_m, tc.lateral_leader_margin)
        obs += crosswalk_gaps(
            f, self.peds, self.crossings, self.crosswalk_setback, self.junctions[f.index]
        )
        stop = _stop_point(
            f,
            t,
            self.entries,
            occupied,
            self.conflicts,
            self.signals,
            alive,
            ec.comfortable_decel,
            tc.conflict_horizon_s,
            tc.ego_due_distance_m,
        )
        if stop is not None:
            obs.append((stop, 0.0))
        end_gap = f.s_table[-1] - f.s - f.length / 2
        if f is self.ego and end_gap < tc.lookahead_m:
            obs.append((end_gap, 0.0))
        v0 = self._desired_speed(f)
        a = idm(f.v, v0, np.inf, 0.0, tc)
        for gap, vl in obs:
            a = min(a, idm(f.v, v0, gap, f.v - vl, tc))
        return float(np.clip(a, -tc.idm_max_decel, tc.idm_accel))

    def _desired_speed(self, f: Follower) -> float:
        """The lowest of the limit (times the driver's factor) and the curve speed over the
        next 3 s (at least 12 m) of the path."""
        lo = int(np.searchsorted(f.s_table, f.s))
        hi = int(np.searchsorted(f.s_table, f.s + max(f.v * 3.0, 12.0))) + 1
        if hi <= lo:
            return 1.0
        limits = self.limits[f.index][lo:hi] * f.desired_factor
        return float(np.min(np.minimum(limits, self.curve_v[f.index][lo:hi])))

    def _advance(self, alive: list[Follower], accel: dict[int, float]) -> None:
        """Integrate the vehicles; traffic leaves at its path's end, the ego stops there."""
        dt, ego = self.dt, self.ego
        for f in alive:
            f.a = accel[f.index]
            f.v = max(0.0, f.v + f.a * dt)
            f.s += f.v * dt
            if f is not ego and f.s > f.s_table[-1] - 1.0:
                f.alive = False
        ego.s = min(ego.s, float(ego.s_table[-1]))


def _align_ego_signal(
    ego: Follower,
    entries: list[tuple[float, int, float]],
    signals: Signals,
    speeds: np.ndarray,
    config: WorldConfig,
    rng: np.random.Generator,
) -> None:
    """Time the ego's first signal: red on arrival with ``ego_red_share``, else green.

    Unconditioned fixed-time plans leave the ego standing at a red for most of a short log;
    conditioning on a free-flow estimate of its arrival keeps stops to a few seconds (a red
    for ``ego_red_wait_s`` after arrival) and the ego mostly moving, as in NAVSIM's logs. A
    green leaves time to clear the whole connector: the scorer's red light is its polygon. The
    node's green is lengthened, where it is shorter, to what clearing takes from a standstill
    at the stop line (a long left turn at turning speed, after a red) plus the margin.
    """
    tc = config.traffic
    front = ego.s + ego.length / 2
    signalled = [e for e in entries if np.isfinite(signals.green_s(e[1]))]
    if not signalled:
        return
    s_entry, c, s_stop = signalled[0]
    dist = max(s_stop - front, 0.0)
    v0, a = ego.v, tc.ego_arrival_accel
    v1 = max(float(np.min(speeds[: int(np.searchsorted(ego.s_table, s_stop)) + 1])), v0, 0.5)
    on_c = ego.lane_at == c
    v_c = max(float(np.min(speeds[on_c])) if on_c.any() else v1, 1.0)
    clear = s_entry - s_stop + (float(np.ptp(ego.s_table[on_c])) if on_c.any() else 0.0)
    clear += ego.length
    ramp = v_c**2 / (2 * a)  # distance to reach the connector's speed from rest
    from_rest = v_c / a + (clear - ramp) / v_c if clear > ramp else float(np.sqrt(2 * clear / a))
    signals.ensure_green(c, from_rest + tc.ego_green_margin_s)
    t1 = (v1 - v0) / a
    d1 = 0.5 * (v0 + v1) * t1
    accelerating = (-v0 + np.sqrt(v0**2 + 2 * a * dist)) / a
    travel = accelerating if dist <= d1 else t1 + (dist - d1) / v1
    arrival = float(travel) - config.warmup_s
    if rng.random() < tc.ego_red_share:
        signals.align(c, arrival + float(rng.uniform(*tc.ego_red_wait_s)))
    else:
        # green long enough to reach and clear the connector (the scorer's red-light polygon)
        slack = signals.green_s(c) - tc.ego_green_margin_s - clear / v_c
        signals.align(c, arrival - float(rng.uniform(0.0, max(slack, 0.0))))


def _stop_point(
    f: Follower,
    t: float,
    entries: dict,
    occupied: dict,
    conflicts: dict,
    signals: Signals,
    alive: list[Follower],
    comfort: float,
    horizon: float,
    due_m: float,
) -> float | None:
    """Gap to the first stop line (or connector entry) where ``f`` must stop, if any.

    A vehicle stops before the stop line of the connector (so it stays off the crosswalk); one
    already past that line but not yet in the connector stops at the connector entry. At amber
    it goes on only if it enters the connector before the red: the scorer judges a red light
    by the connector polygon, not by the stop line.
    """
    front = f.s + f.length / 2
    for s_c, c, s_stop in entries[f.index]:
        if s_c < front - 0.2:
            continue
        dist = (s_stop if s_stop >= front - 0.2 else s_c) - front
        if dist > 45.0:
            return None
        state = signals.state(c, t)
        if state == "red" or (
            state == "amber" and (s_c - front) / max(f.v, 0.1) > signals.time_to_red(c, t)
        ):
            return dist - 0.5
        conf = conflicts.get(c, {})
        if any(
            g != f.index and rear < clear
            for c2, clear in conf.items()
            for g, rear in occupied.get(c2, ())
        ):
            return dist - 0.5
        f_gap = s_c - front
        if any(
            _due_first(f, f_gap, g, entries[g.index], conf, comfort, horizon, due_m) for g in alive
        ):
            return dist - 0.5
        return None
    return None


def _committed(v: float, gap: float, comfort: float) -> bool:
    """Cannot stop comfortably before an entry ``gap`` m ahead (plus a 2 m buffer)."""
    return gap < v**2 / (2 * comfort) + 2.0


def _due_first(
    f: Follower,
    f_gap: float,
    g: Follower,
    g_entries: list[tuple[float, int, float]],
    conf: dict[int, float],
    comfort: float,
    horizon: float,
    due_m: float,
) -> bool:
    """Whether ``f`` must let ``g`` (due on a connector of ``conf``) go first.

    The ego (index -1) has priority at unsignalised junctions once it is due (within
    ``due_m`` of its entry or ``horizon`` s; ``f_gap`` is ``f``'s own gap to its entry): it yields only to vehicles that can no longer
    stop comfortably, and traffic yields to it unless committed itself. Without that, a stream
    of traffic starves the ego, which then stands for a whole log. Traffic among itself yields
    to lower-indexed vehicles (a total order, so no deadlock).
    """
    if g is f:
        return False
    g_front = g.s + g.length / 2
    for s_g, c2, _ in g_entries:
        if c2 not in conf or s_g <= g_front:
            continue
        gap = s_g - g_front
        if g.index == -1:
            due = gap < due_m or (g.v > 0.1 and gap / g.v < horizon)
            return due and not _committed(f.v, f_gap, comfort)
        if g.v < 1.0 or gap / g.v >= horizon:
            continue
        if f.index == -1:
            return _committed(g.v, gap, comfort)
        return g.index < f.index
    return False


def _step_pedestrians(peds: list[Pedestrian], ego: Follower, t: float, dt: float) -> None:
    """Walk; a crossing pedestrian waits at the kerb while the ego is moving and within 30 m
    or 4 s of the crosswalk (then the ego yields to them, see ``traffic.crosswalk_gaps``)."""
    ex, ey, _ = ego.pose()
    for p in peds:
        if p.crossing and p.s == 0.0:
            mid = p.path.mean(axis=0)
            near = np.hypot(mid[0] - ex, mid[1] - ey) < max(30.0, 4.0 * ego.v)
            if t < p.start_time or (near and ego.v > 1.0):
                p.v = 0.0
                continue
        p.v = p.speed if p.s < p.s_table[-1] else 0.0
        p.s = min(p.s + p.v * dt, float(p.s_table[-1]))
        if p.crossing and p.s == 0.0:
            p.s = 1e-6


def _keyframe(
    t: float,
    ego: Follower,
    vehicles: list[Follower],
    peds: list[Pedestrian],
    statics: list[StaticObject],
    signals: Signals,
    rng_m: float,
    rear: float,
) -> Keyframe:
    cx, cy, h = ego.pose()
    rear_pose = (cx - rear * np.cos(h), cy - rear * np.sin(h), h)
    agents = world_agents(ego, vehicles, peds, statics, (cx, cy), rng_m)
    kappa = ego.kappa()
    return Keyframe(
        t,
        rear_pose,
        (cx, cy, h),
        ego.s,
        ego.v,
        ego.a,
        ego.v**2 * kappa,
        ego.v * kappa,
        agents,
        signals.lights(t),
    )


def world_agents(
    ego: Follower,
    vehicles: list[Follower],
    peds: list[Pedestrian],
    statics: list[StaticObject],
    center: tuple[float, float] | None = None,
    reach: float = float("inf"),
) -> list[Agent]:
    """Every agent but the ego as annotation rows (vehicles, pedestrians, static objects, in that
    order), those within ``reach`` of ``center`` when one is given."""

    def near(x: float, y: float) -> bool:
        return center is None or np.hypot(x - center[0], y - center[1]) < reach

    agents: list[Agent] = []
    for f in vehicles:
        if f is ego:
            continue
        x, y, fh = f.pose()
        if near(x, y):
            agents.append(
                Agent(
                    f"veh{f.index}",
                    "vehicle",
                    (x, y, f.height / 2, f.length, f.width, f.height, fh),
                    (f.v * np.cos(fh), f.v * np.sin(fh)),
                    f.color,
                )
            )
    for k, p in enumerate(peds):
        x, y, ph = p.pose()
        if near(x, y):
            pl, pw, hh = PEDESTRIAN_SIZE
            agents.append(
                Agent(
                    f"ped{k}",
                    "pedestrian",
                    (x, y, hh / 2, pl, pw, hh, ph),
                    (p.v * np.cos(ph), p.v * np.sin(ph)),
                    (60, 70, 140),
                )
            )
    for k, o in enumerate(statics):
        if near(o.x, o.y):
            agents.append(
                Agent(
                    f"obj{k}",
                    o.name,
                    (o.x, o.y, o.height / 2, o.length, o.width, o.height, o.yaw),
                    (0.0, 0.0),
                    o.color,
                )
            )
    return agents
