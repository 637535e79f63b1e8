"""The bench file: which instruments drive the card, and the limits they must respect.

A bench file is YAML, read with :func:`algorithms.yaml_files.read_yaml` and
validated strictly (unknown keys, wrong types and inconsistent limits raise
:class:`~algorithms.errors.ConfigError` naming the field and the value)::

    schema_version: 1
    name: emulator
    visa_library: "@py"            # pyvisa backend: "@py" (pyvisa-py), "" (NI-VISA), "x.yaml@sim"
    piezo:                          # Thorlabs MDT693-style controller
      resource: TCPIP::127.0.0.1::5025::SOCKET
      controller_max_v: 150.0       # the controller's own output limit
      hard_limit_v: 120.0           # never command above this (<= controller_max_v)
      settle_s: 0.0
      readback_tolerance_v: 0.15    # the readback shows 0.1 V; setpoints have 0.001 V
    meter:                          # SCPI power meter (MEAS:POW? in W)
      resource: TCPIP::127.0.0.1::5025::SOCKET
      wavelength_nm: 1550.0
      averaging_count: 10
    axes:
      x: {channel: x, min_v: 0.0, max_v: 120.0}
      y: {channel: y, min_v: 0.0, max_v: 120.0}

Frames. Axis limits ``min_v``/``max_v`` are in the stage frame the aligners use
(0-120 V = 15 um, :mod:`algorithms.stage`). An axis maps to controller volts by
``controller_v = offset_v + scale * stage_v`` (default offset 0, scale 1: the
frames coincide). The piezo ``hard_limit_v`` is in controller volts; every axis's
range, mapped, must lie in ``0..hard_limit_v`` and ``hard_limit_v`` must not exceed
``controller_max_v``, so a bench file that would let the tuner drive the
controller past its own limit is refused on load.
"""

from __future__ import annotations

import os
import re
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from algorithms.base import validation_message
from algorithms.errors import ConfigError
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V
from algorithms.yaml_files import read_yaml

#: Version of the bench-file layout this code reads.
BENCH_SCHEMA_VERSION = 1


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class AxisConfig(_Frozen):
    """One stage axis: its controller channel, limits and frame mapping.

    Attributes:
        channel: the controller channel driving this axis (``x``, ``y`` or ``z``).
        min_v: lowest stage-frame voltage the tuner may command (V).
        max_v: highest stage-frame voltage the tuner may command (V).
        offset_v: controller volts at stage 0 V.
        scale: controller volts per stage volt (> 0).
    """

    channel: Literal["x", "y", "z"]
    min_v: float = Field(STAGE_MIN_V, ge=STAGE_MIN_V, le=STAGE_MAX_V)
    max_v: float = Field(STAGE_MAX_V, ge=STAGE_MIN_V, le=STAGE_MAX_V)
    offset_v: float = 0.0
    scale: float = Field(1.0, gt=0.0, le=10.0)

    @model_validator(mode="after")
    def _ordered(self) -> AxisConfig:
        if not self.min_v < self.max_v:
            raise ValueError(f"min_v={self.min_v} V must be below max_v={self.max_v} V")
        return self

    def to_controller_v(self, stage_v: float) -> float:
        """Controller volts for a stage-frame voltage."""
        return self.offset_v + self.scale * stage_v

    def to_stage_v(self, controller_v: float) -> float:
        """Stage-frame volts for a controller voltage."""
        return (controller_v - self.offset_v) / self.scale


class _Instrument(_Frozen):
    resource: str = Field(min_length=1, description="VISA resource name.")
    timeout_ms: int = Field(2000, ge=1, le=600_000, description="I/O timeout of one call (ms).")
    retries: int = Field(
        1, ge=0, le=10, description="Extra attempts of a query that timed out or was garbled."
    )
    read_termination: str = "\n"
    write_termination: str = "\n"
    baud_rate: int | None = Field(None, ge=300, description="Serial (ASRL) resources only.")
    idn_query: str | None = Field(None, description="Identity query sent on open (None: none).")
    init_commands: tuple[str, ...] = Field((), description="Commands written once on open.")


class PiezoConfig(_Instrument):
    """The piezo controller (Thorlabs MDT693-style ``xvoltage=V`` / ``xvoltage?``).

    Attributes:
        controller_max_v: the controller's own output limit (V).
        hard_limit_v: the highest controller voltage the tuner may command (V).
        settle_s: wait after writing a move before reading back (s).
        readback_tolerance_v: the largest accepted |readback - setpoint| (V); the
            readback's display resolution (0.1 V on an MDT693) must fit inside it.
    """

    driver: Literal["visa"] = "visa"
    read_termination: str = "\r"
    write_termination: str = "\r"
    idn_query: str | None = "id?"
    controller_max_v: float = Field(gt=0.0, le=1000.0)
    hard_limit_v: float = Field(gt=0.0, le=1000.0)
    settle_s: float = Field(0.0, ge=0.0, le=10.0)
    readback_tolerance_v: float = Field(0.15, gt=0.0, le=10.0)

    @property
    def hard_limit_controller(self) -> float:
        """The hard limit in controller units (V)."""
        return self.hard_limit_v

    @property
    def unit(self) -> str:
        return "V"

    @model_validator(mode="after")
    def _below_controller(self) -> PiezoConfig:
        if self.hard_limit_v > self.controller_max_v:
            raise ValueError(
                f"hard_limit_v={self.hard_limit_v} V exceeds the controller's own limit "
                f"controller_max_v={self.controller_max_v} V; expected hard_limit_v <= "
                "controller_max_v"
            )
        return self


class GcsPiezoConfig(_Frozen):
    """A PI piezo controller spoken to in GCS through PIPython's TCP client (``driver: gcs``).

    Attributes:
        host: the controller's IP address or host name.
        port: its GCS TCP port (PI's default 50000).
        timeout_ms: I/O timeout of one GCS call (ms).
        x_axis: the GCS axis identifier driving stage x (``"1"``, ``"A"``...).
        y_axis: the GCS axis identifier driving stage y.
        unit: the controller's position unit (closed loop: ``um``).
        controller_max: the controller's own travel in ``unit``.
        hard_limit: the highest position the tuner may command, in ``unit``.
        servo_on: switch the servos on when opening (False: require them on).
        on_target_timeout_s: how long a move may take to report on target (s).
        on_target_poll_s: wait between on-target queries (s).
        position_tolerance: the largest accepted |POS? - target| in ``unit``.
        settle_s: extra wait after on target, before the readback (s).
    """

    driver: Literal["gcs"]
    host: str = Field(min_length=1)
    port: int = Field(50000, ge=1, le=65535)
    timeout_ms: int = Field(2000, ge=1, le=600_000)
    x_axis: str = Field("1", min_length=1, max_length=16, pattern=r"^[A-Za-z0-9_]+$")
    y_axis: str = Field("2", min_length=1, max_length=16, pattern=r"^[A-Za-z0-9_]+$")
    unit: Literal["um", "V"] = "um"
    controller_max: float = Field(gt=0.0, le=10_000.0)
    hard_limit: float = Field(gt=0.0, le=10_000.0)
    servo_on: bool = True
    on_target_timeout_s: float = Field(2.0, gt=0.0, le=600.0)
    on_target_poll_s: float = Field(0.001, ge=0.0, le=1.0)
    position_tolerance: float = Field(0.01, gt=0.0, le=100.0)
    settle_s: float = Field(0.0, ge=0.0, le=10.0)

    @model_validator(mode="after")
    def _gcs_consistent(self) -> GcsPiezoConfig:
        if self.hard_limit > self.controller_max:
            raise ValueError(
                f"hard_limit={self.hard_limit} {self.unit} exceeds the controller's travel "
                f"controller_max={self.controller_max} {self.unit}; expected hard_limit <= "
                "controller_max"
            )
        if self.x_axis == self.y_axis:
            raise ValueError(f"x_axis and y_axis are both {self.x_axis!r}; expected two axes")
        return self

    @property
    def hard_limit_controller(self) -> float:
        """The hard limit in controller units (``unit``)."""
        return self.hard_limit

    @property
    def controller_max_v(self) -> float:
        """The controller's travel in its units (named as the VISA piezo's for summaries)."""
        return self.controller_max

    @property
    def resource(self) -> str:
        """Where the controller is, for messages (``gcs://host:port``)."""
        return f"gcs://{self.host}:{self.port}"


class MeterConfig(_Instrument):
    """The optical power meter (SCPI: ``MEAS:POW?`` in W).

    Attributes:
        wavelength_nm: set with ``SENS:CORR:WAV`` on open and verified.
        averaging_count: set with ``SENS:AVER:COUN`` on open and verified.
        max_power_w: readings above this are an out-of-range answer (SCPI's
            overrange 9.9E37, a unit mix-up).
        negative_floor_w: readings in ``[-negative_floor_w, 0)`` (a zeroed meter's
            dark offset) read as 0 W; lower readings are a fault.
    """

    idn_query: str | None = "*IDN?"
    wavelength_nm: float = Field(gt=100.0, le=20_000.0)
    averaging_count: int = Field(1, ge=1, le=100_000)
    max_power_w: float = Field(1.0, gt=0.0)
    negative_floor_w: float = Field(0.0, ge=0.0)


class Axes(_Frozen):
    """The two stage axes."""

    x: AxisConfig
    y: AxisConfig


class BenchConfig(_Frozen):
    """A validated bench file (see the module docstring for the layout).

    Attributes:
        schema_version: layout version (<= :data:`BENCH_SCHEMA_VERSION`).
        name: free label printed in summaries.
        visa_library: the pyvisa backend (``"@py"``: pyvisa-py).
        piezo: the piezo controller.
        meter: the power meter.
        axes: X and Y.
    """

    schema_version: int = Field(BENCH_SCHEMA_VERSION, ge=1, le=BENCH_SCHEMA_VERSION)
    name: str | None = None
    visa_library: str = "@py"
    piezo: Annotated[PiezoConfig | GcsPiezoConfig, Field(discriminator="driver")]
    meter: MeterConfig
    axes: Axes

    @model_validator(mode="before")
    @classmethod
    def _default_driver(cls, data: Any) -> Any:
        """A piezo without ``driver`` is the VISA (ASCII) one."""
        if isinstance(data, dict) and isinstance(data.get("piezo"), dict):
            data = {**data, "piezo": {"driver": "visa", **data["piezo"]}}
        return data

    @model_validator(mode="after")
    def _limits_consistent(self) -> BenchConfig:
        if self.axes.x.channel == self.axes.y.channel:
            raise ValueError(
                f"axes.x and axes.y both use channel {self.axes.x.channel!r}; "
                "expected two different controller channels"
            )
        for axis_name in ("x", "y"):
            axis = getattr(self.axes, axis_name)
            for key in ("min_v", "max_v"):
                controller_v = axis.to_controller_v(getattr(axis, key))
                hard = self.piezo.hard_limit_controller
                unit = self.piezo.unit
                if not 0.0 <= controller_v <= hard:
                    visa_volts = unit == "V" and self.piezo.driver == "visa"
                    field = "hard_limit_v" if visa_volts else "hard_limit"
                    raise ValueError(
                        f"axes.{axis_name}.{key}={getattr(axis, key)} V maps to "
                        f"{controller_v:g} controller {unit}, outside 0-{hard:g} {unit} "
                        f"(piezo.{field}); expected the axis range inside the hard limit"
                    )
        return self

    @property
    def bounds_v(self) -> tuple[float, float]:
        """The stage-frame travel both axes allow (the intersection of their ranges)."""
        low = max(self.axes.x.min_v, self.axes.y.min_v)
        high = min(self.axes.x.max_v, self.axes.y.max_v)
        if not low < high:
            raise ConfigError(f"axes x and y ranges do not overlap ({low}-{high} V)")
        return (low, high)

    def limits_text(self) -> str:
        """One line with each axis's limits in both frames."""
        parts = []
        for name in ("x", "y"):
            axis = getattr(self.axes, name)
            parts.append(
                f"{name} (channel {axis.channel}): {axis.min_v:g}-{axis.max_v:g} V stage = "
                f"{axis.to_controller_v(axis.min_v):g}-{axis.to_controller_v(axis.max_v):g} V "
                "controller"
            )
        parts.append(
            f"hard limit {self.piezo.hard_limit_controller:g} {self.piezo.unit} <= controller "
            f"{self.piezo.controller_max_v:g} {self.piezo.unit}"
        )
        return "; ".join(parts)


def bench_from_mapping(data: object, source: str = "<bench>") -> BenchConfig:
    """Validate a loaded YAML document as a bench file.

    Raises:
        ConfigError: not a mapping, or a field fails validation (named with its value).
    """
    if not isinstance(data, dict):
        raise ConfigError(
            f"{source}: expected a bench mapping with keys piezo, meter, axes; "
            f"got {type(data).__name__}"
        )
    version = data.get("schema_version", BENCH_SCHEMA_VERSION)
    if (
        isinstance(version, int)
        and not isinstance(version, bool)
        and version > BENCH_SCHEMA_VERSION
    ):
        raise ConfigError(
            f"{source}: schema_version {version} is newer than this aligntune understands "
            f"({BENCH_SCHEMA_VERSION}); upgrade aligntune to load it"
        )
    try:
        return BenchConfig.model_validate(_tuples(data), strict=True)
    except ValidationError as error:
        message = re.sub(r"\bpiezo\.(visa|gcs)\.", "piezo.", validation_message(error))
        raise ConfigError(f"{source}: {message}") from None


def _tuples(value: object) -> object:
    """YAML lists as tuples (strict validation wants tuples for tuple fields)."""
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def read_bench(path: str | os.PathLike[str]) -> BenchConfig:
    """Read and validate the bench file at ``path``.

    Raises:
        ConfigError: unreadable file, invalid YAML or an invalid bench.
    """
    return bench_from_mapping(read_yaml(path, "bench file"), str(path))
