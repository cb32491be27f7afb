"""The tuning of one robot agent: its rates, its sensor, its pilot and evidence filter, how it is
controlled (on board or by the edge) and what it accepts from the network.

One frozen value, shared by the agent's parts (`robot_agent.agent` builds them from it) and by the
edge-side controller host (edgefleet.central), whose decisions must be the robots' own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from robot_agent.evidence import EvidenceConfig
from robot_agent.kinematics import Perturbation
from robot_agent.pilot import PilotConfig
from robot_agent.safety import SafetyConfig
from shared.bounds import DEFAULT_MAX_LEASE_S
from shared.transport import SIGHTINGS_HISTORY


@dataclass(frozen=True, kw_only=True)
class AgentConfig:
    """Rates in Hz, speeds in m/s, times in seconds."""

    rate_hz: float = 20.0  # control rate (the loop that calls `tick` keeps it)
    pose_rate_hz: float = 10.0  # 10-50; at most one pose per tick (central mode: every tick)
    status_rate_hz: float = 1.0  # and on every mode change (at most every 100 ms)
    cruise_speed_mps: float = 0.5
    pose_max_age_s: float = 1.0  # other robots' poses older than this are dropped
    blocked_after_s: float = 5.0  # avoiding this long without a break: status error "blocked"
    route_inbox_len: int = 64
    pose_inbox_len: int = 10_000
    sensor_beams: int = 180  # 2° apart: sparser scans leave gaps in the fused map (see docs)
    sensor_range_m: float = 5.0
    sensor_noise_m: float = 0.01
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)
    pilot: PilotConfig = field(default_factory=PilotConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)  # the gap kept from other robots
    perturbation: Perturbation = field(
        default_factory=lambda: Perturbation(noise_v_mps=0.01, noise_w_radps=0.03, slip_radps=0.05)
    )
    # "onboard": the robot decides; "central": the edge decides (pose and scan out every tick, commands in)
    control: Literal["onboard", "central"] = "onboard"
    command_timeout_s: float = 0.5  # central: no command newer than this, and the robot stops
    cmd_inbox_len: int = 64
    # sightings kept on board for an edge that missed them (down, restarting, a cut link): 256 messages
    # are a minute at the evidence filter's 4 Hz cap, several minutes at a parked robot's keep-alive rate
    sightings_history: int = SIGHTINGS_HISTORY
    # where the other robots' positions come from: every robot's pose key ("poses"), or the edge's
    # FleetView ("edge": for routers whose access rules let a robot read no other robot's keys)
    others_from: Literal["poses", "edge"] = "poses"
    max_lease_s: float = DEFAULT_MAX_LEASE_S  # a route leased for longer is refused (shared.bounds)
    margin_m: float = 10.0  # coordinates received must lie within the map plus this (shared.bounds)

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "pose_rate_hz",
            "status_rate_hz",
            "cruise_speed_mps",
            "pose_max_age_s",
            "command_timeout_s",
            "max_lease_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if self.control not in ("onboard", "central"):
            raise ValueError(f"control must be 'onboard' or 'central', got {self.control!r}")
        if self.others_from not in ("poses", "edge"):
            raise ValueError(f"others_from must be 'poses' or 'edge', got {self.others_from!r}")


__all__ = ["AgentConfig"]
