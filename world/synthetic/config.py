"""Configuration of the synthetic driving world (every tunable constant lives here).

Where NAVSIM/OpenScene fixes a value (2 Hz keyframes, camera layout, LiDAR fields, the 20 m /
±2 m command rule) the default follows it; the rest are choices made for a plausible,
fast-to-generate world and are documented per field.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from artemis.core.config import dataclass_from_dict
from artemis.world.layouts import LAYOUTS  # also importable from here, as before

# nuPlan locations, their map versions (nuplan-maps-v1.0.json), UTM EPSG and the local
# origin (metres) where synthetic tiles are laid out.
LOCATIONS: dict[str, dict[str, Any]] = {
    "us-nv-las-vegas-strip": {
        "version": "9.15.1915",
        "epsg": 32611,
        "origin": (664000.0, 3997000.0),
    },
    "us-ma-boston": {"version": "9.12.1817", "epsg": 32619, "origin": (330000.0, 4690000.0)},
    "us-pa-pittsburgh-hazelwood": {
        "version": "9.17.1937",
        "epsg": 32617,
        "origin": (585000.0, 4477000.0),
    },
    "sg-one-north": {"version": "9.17.1964", "epsg": 32648, "origin": (365000.0, 143000.0)},
}
MAPS_JSON = "nuplan-maps-v1.0.json"
REGISTRY_JSON = "synthetic_world.json"
# Camera yaw (deg, left positive) around the vehicle, as NAVSIM's rig (F0 front, L/R 0-2, B0 back).
CAMERA_YAW_DEG: dict[str, float] = {
    "CAM_F0": 0.0, "CAM_L0": 55.0, "CAM_L1": 110.0, "CAM_L2": 160.0,
    "CAM_R0": -55.0, "CAM_R1": -110.0, "CAM_R2": -160.0, "CAM_B0": 180.0,
}  # fmt: skip


@dataclass(frozen=True)
class RoadConfig:
    """Procedural road networks. Lengths in m, speeds in m/s."""

    layouts: tuple[str, ...] = LAYOUTS
    lane_width: tuple[float, float] = (3.3, 3.9)
    lanes_per_direction: tuple[int, int] = (1, 3)
    speed_limits: tuple[float, ...] = (11.2, 13.4, 15.6, 17.9)
    arm_length: tuple[float, float] = (170.0, 230.0)
    segment_length: tuple[float, float] = (110.0, 170.0)
    continuation_gap: float = 6.0
    junction_margin: float = 12.0
    max_turn: float = 2.3  # rad; sharper movements (U-turn-like) get no connector
    max_curvature: float = 1.0 / 90.0
    roundabout_radius: tuple[float, float] = (18.0, 26.0)
    # Ring angle left on either side of an arm for its entry and exit connectors (at most half
    # the arm spacing less 5°). An entry that turns 90° from the radial arm onto the ring within
    # that angle needs about 30° for a 13-19 m radius; 12° gave 4 m, which no box fits.
    roundabout_gap_deg: float = 30.0
    # Circulatory lane width of a roundabout over the lane width: single-lane roundabouts are
    # built 4.9-6.1 m wide (FHWA), so a car swept along the ring's S-curves (entry right, ring
    # left, exit right) keeps its box on it.
    roundabout_lane_factor: float = 1.5
    walkway_width: tuple[float, float] = (2.0, 3.5)
    kerb_height: float = 0.15
    crosswalk_width: float = 4.0
    stop_line_depth: float = 0.5
    signalized_share: float = 0.7
    carpark_share: float = 0.3
    sample_step: float = 1.0
    connector_points: int = 24
    tile_pitch: float = 1000.0
    tiles_per_row: int = 100
    max_tiles_per_split: int = 2000
    split_bands: int = 64
    band_pitch: float = 20000.0


@dataclass(frozen=True)
class TrafficConfig:
    """Other road users. IDM parameters follow Treiber's defaults for urban traffic."""

    vehicles_per_100m_lane: tuple[float, float] = (0.6, 1.6)
    idm_accel: float = 1.5
    idm_decel: float = 2.5
    idm_max_decel: float = 7.0
    idm_time_headway: float = 1.5
    idm_min_gap: float = 2.5
    idm_delta: float = 4.0
    desired_speed_factor: tuple[float, float] = (0.8, 1.05)
    max_lateral_accel: float = 2.0
    lookahead_m: float = 70.0
    lateral_leader_margin: float = 0.6
    conflict_horizon_s: float = 3.0
    # The ego claims an unsignalised junction once this close to its connector entry.
    ego_due_distance_m: float = 10.0
    pedestrians: tuple[int, int] = (2, 8)
    crossing_share: float = 0.3
    pedestrian_speed: tuple[float, float] = (0.9, 1.6)
    parked_cars: tuple[int, int] = (3, 10)
    static_objects: tuple[int, int] = (0, 5)
    buildings_per_100m: tuple[float, float] = (1.0, 3.0)
    green_s: tuple[float, float] = (7.0, 12.0)
    amber_s: float = 3.0
    all_red_s: float = 1.0
    annotation_range_m: float = 100.0
    spawn_radius_m: float = 130.0  # traffic is spawned only this close to the ego path
    # The ego's first signal is timed on its estimated arrival (free flow at ego_arrival_accel):
    # red for ego_red_wait_s more seconds with ego_red_share, else green with at least
    # ego_green_margin_s of green left (see simulate._align_ego_signal).
    ego_red_share: float = 0.35
    ego_red_wait_s: tuple[float, float] = (1.5, 7.0)
    ego_green_margin_s: float = 2.0
    ego_arrival_accel: float = 1.2


@dataclass(frozen=True)
class EgoConfig:
    """The expert driver (a Chrysler Pacifica as nuPlan's: length 5.176, width 2.297)."""

    length: float = 5.176
    width: float = 2.297
    height: float = 1.777
    rear_axle_to_center: float = 1.461
    initial_speed_factor: tuple[float, float] = (0.0, 1.0)
    desired_speed_factor: tuple[float, float] = (0.85, 1.0)
    # A lane change where a later roadblock of the route needs another lane (none of the
    # layouts has one today: the ego starts in a lane that serves its route).
    lane_change_length: tuple[float, float] = (35.0, 55.0)
    # Unused: voluntary lane changes inside a log fail the scorer's lane keeping on every token
    # that sees them (and cut in without looking); kept so that registries written with it load.
    lane_change_share: float = 0.0
    comfortable_decel: float = 3.0
    # The ego's curve speed: sqrt(max_lateral_accel / curvature), below traffic's 2.0 (about
    # 13 km/h in a 10 m right turn). Tracked by the scorer from a token that starts mid-turn
    # (steering 0, the devkit's initial state), the box swings out by ~4 s x the yaw rate and
    # back towards the exit arm's kerb: at 2.0 m/s² that left the lane on 14 of 715 tokens
    # (seed 4040), 4 at 1.2.
    max_lateral_accel: float = 1.2


@dataclass(frozen=True)
class CommandConfig:
    """OpenScene's driving-command rule plus the share of frames whose command is wrong.

    ``disagreement_share`` is the expected share of frames whose command disagrees with the
    driven route (the paper observes such noise in navtrain); each log gets one contiguous run
    of ``floor(share·n + u)`` such frames (u uniform), so the share is exact in expectation and
    within 1/n per log.
    """

    lookahead_m: float = 20.0
    lateral_threshold_m: float = 2.0
    disagreement_share: float = 0.075


@dataclass(frozen=True)
class SensorConfig:
    """Cameras (pinhole, NAVSIM-like rig) and the merged LiDAR (one simulated top sensor).

    ``rendered_cameras``: every camera of the rig by default, so each camera the logs list has
    its file. A subset (for example the three front cameras that ARTEMIS and Transfuser use,
    to generate training data faster) leaves the others in the logs with their calibration and
    ``data_path`` None: no file is claimed that was not written. The image size defaults to
    640×360, one third of NAVSIM's native 1920×1080 (``with_image_size(1920, 1080)``, the CLI's
    ``--image-size 1920x1080``), where the intrinsics are NAVSIM's: f = 1545 px, principal point
    (960, 560).
    """

    image_width: int = 640
    image_height: int = 360
    reference_width: int = 1920
    reference_height: int = 1080
    reference_focal: float = 1545.0
    reference_cy: float = 560.0
    camera_height: float = 1.55
    camera_forward: float = 0.2
    camera_pitch_deg: float = 0.0
    rendered_cameras: tuple[str, ...] = tuple(CAMERA_YAW_DEG)
    jpeg_quality: int = 90
    near_plane: float = 0.3
    render_range_m: float = 90.0
    dash_length: float = 3.0
    dash_gap: float = 6.0
    marking_width: float = 0.15
    lidar_translation: tuple[float, float, float] = (1.5, 0.0, 1.8)
    lidar_elevation_deg: tuple[float, float] = (-25.0, 10.0)
    lidar_rings: int = 32
    lidar_azimuth_steps: int = 720
    lidar_range_m: float = 80.0
    lidar_noise_m: float = 0.02


TURNS: tuple[str, ...] = ("left", "right", "straight")


@dataclass(frozen=True)
class MixConfig:
    """The scenario mix a split is asked for (``artemis world generate --layouts/--turns``).

    ``layouts``: weight per road layout (``LAYOUTS`` order), ``turns``: weight per turn at the
    ego's junction (``TURNS`` order; among the turns the junction offers). ``None`` draws
    uniformly, exactly as generation always did, so the same seed keeps its logs.
    """

    layouts: tuple[float, ...] | None = None
    turns: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name, weights, size in (
            ("layouts", self.layouts, len(LAYOUTS)),
            ("turns", self.turns, len(TURNS)),
        ):
            if weights is None:
                continue
            if len(weights) != size or min(weights) < 0 or sum(weights) <= 0:
                raise ValueError(
                    f"mix {name}: {size} non-negative weights with a positive sum, got {weights}"
                )


@dataclass(frozen=True)
class WorldConfig:
    """Everything that shapes a synthetic split."""

    frames_per_log: tuple[int, int] = (26, 36)
    keyframe_hz: float = 2.0
    sim_hz: float = 10.0
    warmup_s: float = 2.0
    road: RoadConfig = field(default_factory=RoadConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    command: CommandConfig = field(default_factory=CommandConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    mix: MixConfig = field(default_factory=MixConfig)

    @property
    def steps_per_frame(self) -> int:
        return round(self.sim_hz / self.keyframe_hz)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WorldConfig:
        return dataclass_from_dict(cls, data)

    def with_image_size(self, width: int, height: int) -> WorldConfig:
        """A copy with another raw camera image size (intrinsics scale with it)."""
        if width < 16 or height < 16:
            raise ValueError(f"image size {width}x{height} is too small (minimum 16x16)")
        return self._with_sensors(image_width=width, image_height=height)

    def with_cameras(self, names: tuple[str, ...]) -> WorldConfig:
        """A copy that renders only the cameras ``names`` (the logs still list all 8)."""
        names = tuple(n.upper() for n in names)
        unknown = sorted(set(names) - set(CAMERA_YAW_DEG))
        if unknown or not names:
            raise ValueError(
                f"cameras {unknown or '(none)'}: expected some of {list(CAMERA_YAW_DEG)}"
            )
        rendered = tuple(n for n in CAMERA_YAW_DEG if n in names)
        return self._with_sensors(rendered_cameras=rendered)

    def with_mix(
        self, layouts: dict[str, float] | None, turns: dict[str, float] | None
    ) -> WorldConfig:
        """A copy asking for a scenario mix: names → weights; unnamed layouts/turns get 0."""

        def weights(given: dict[str, float] | None, names: tuple[str, ...]) -> tuple | None:
            if given is None:
                return None
            unknown = sorted(set(given) - set(names))
            if unknown:
                raise ValueError(f"unknown {unknown}: expected some of {list(names)}")
            return tuple(float(given.get(n, 0.0)) for n in names)

        mix = MixConfig(weights(layouts, LAYOUTS), weights(turns, TURNS))
        return WorldConfig(**{**{f.name: getattr(self, f.name) for f in fields(self)}, "mix": mix})

    def _with_sensors(self, **changes: Any) -> WorldConfig:
        sensors = SensorConfig(**{**asdict(self.sensors), **changes})
        return WorldConfig(
            **{**{f.name: getattr(self, f.name) for f in fields(self)}, "sensors": sensors}
        )
