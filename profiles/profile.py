"""A device profile as typed records, built once from the validated TOML (``ascsw.profiles.validate``).

Every tool reads a profile's facts through these attributes instead of indexing the parsed TOML: a renamed key
breaks here, in one place, not silently in forty. What the tools do not read (JetPack versions, power-mode
clocks, sources) stays available in ``raw`` and in the sections' ``extra``.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Dict, Mapping, Optional, Tuple


def figure(entry: Any) -> Any:
    """A hardware figure's number, whether written plain or as {value, status, source}."""
    return entry.get("value") if isinstance(entry, dict) else entry


@dataclasses.dataclass(frozen=True)
class Hardware:
    """The hardware table; figures by name (``figure("peak_int8_tops")``), ``None`` where the profile has none."""

    table: Mapping[str, Any]

    def figure(self, key: str) -> Optional[float]:
        v = figure(self.table.get(key))
        return None if v is None else float(v)

    def entry(self, key: str) -> Any:
        """The figure as written (with its status and source, where it has them)."""
        return self.table.get(key)

    @property
    def power_modes(self) -> Dict[str, Dict[str, Any]]:
        return dict(self.table.get("power_modes", {}) or {})


@dataclasses.dataclass(frozen=True)
class Software:
    max_onnx_opset: int
    onnx_exporter: str
    precisions: Tuple[str, ...]
    formats: Tuple[str, ...]
    int8_activations: str
    refused_precisions: Mapping[str, str]
    extra: Mapping[str, Any]


@dataclasses.dataclass(frozen=True)
class Execution:
    providers: Tuple[str, ...]
    intra_op_threads: Optional[int]
    extra: Mapping[str, Any]


@dataclasses.dataclass(frozen=True)
class Deployment:
    budget_ms: float = 30.0  # the default: 30 FPS with a 10% margin for the rest of the robot
    realtime_fps: float = 30.0


@dataclasses.dataclass(frozen=True)
class Protocol:
    warmup_s: float
    duration_s: float
    min_iterations: int
    pin_clocks: Optional[str]

    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Profile:
    name: str
    description: str
    device_name: str
    path: str
    hardware: Hardware
    software: Software
    execution: Execution
    deployment: Deployment
    protocol: Protocol
    detect: Tuple[str, ...]
    aliases: Tuple[str, ...]
    reference: Tuple[Mapping[str, Any], ...]
    tensorrt_points: bool
    objective: Mapping[str, Any]  # what SW tuning maximises (read by ascsw.evaluation.objective)
    raw: Mapping[str, Any]

    @property
    def is_host(self) -> bool:
        return self.name == "host"

    @classmethod
    def from_dict(cls, d: Dict[str, Any], path: str) -> "Profile":
        """From a TOML table that ``validate`` accepted (types are not checked again here)."""
        sw, ex, dep, pr = d["software"], d["execution"], d.get("deployment", {}), d["protocol"]
        known_sw = {f.name for f in dataclasses.fields(Software)}
        return cls(
            name=d["name"], description=d["description"], device_name=d.get("device_name", d["name"]), path=path,
            hardware=Hardware(d["hardware"]),
            software=Software(max_onnx_opset=sw["max_onnx_opset"], onnx_exporter=sw["onnx_exporter"],
                              precisions=tuple(sw["precisions"]), formats=tuple(sw["formats"]),
                              int8_activations=sw["int8_activations"],
                              refused_precisions=dict(sw.get("refused_precisions", {})),
                              extra={k: v for k, v in sw.items() if k not in known_sw}),
            execution=Execution(providers=tuple(ex.get("providers", [])), intra_op_threads=ex.get("intra_op_threads"),
                                extra={k: v for k, v in ex.items() if k not in ("providers", "intra_op_threads")}),
            deployment=Deployment(**{k: float(dep[k]) for k in ("budget_ms", "realtime_fps") if k in dep}),
            protocol=Protocol(warmup_s=float(pr.get("warmup_s", 0.2)), duration_s=float(pr.get("duration_s", 3.0)),
                              min_iterations=int(pr.get("min_iterations", 10)), pin_clocks=pr.get("pin_clocks")),
            detect=tuple(d.get("detect", [])), aliases=tuple(d.get("aliases", [])),
            reference=tuple(d.get("reference", [])), tensorrt_points=bool(d.get("tensorrt_points", False)),
            objective=dict(d.get("objective", {})), raw=d)
