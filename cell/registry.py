"""The device kinds the cell can run with, and the configuration model they make together.

Each kind of camera, arm and gun registers its settings model and a factory that builds the (not yet
connected) device from them, as lerobot registers one config class per device. The registry turns
those into one pydantic model whose device sections are discriminated unions on ``kind``, so each
kind validates its own keys. A plug-in (the simulator) registers its kinds, and may add a section of
its own (``[sim]``) and name itself the default for a role; nothing else in the cell knows it exists.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import Field, ValidationError, create_model, model_validator

from cell.config import CellConfig, ConfigError, read_toml
from drivers.settings import ArmSettings, CameraSettings, DeviceSettings, GunSettings, Settings

Role = Literal["camera", "arm", "gun"]
ROLES: tuple[Role, ...] = ("camera", "arm", "gun")
_BASES: dict[Role, type[DeviceSettings]] = {"camera": CameraSettings, "arm": ArmSettings, "gun": GunSettings}


@dataclass
class BuildContext:
    """What a factory may use while the job's devices are built: the configuration, the run folder,
    the ExitStack the devices open in, the arm once it is open (a simulated camera rides on whatever
    arm the cell has), and ``shared``, where a plug-in keeps the one world its devices live in."""

    config: CellConfig
    run_dir: Path
    stack: contextlib.ExitStack
    arm: Any = None
    shared: dict[str, Any] = field(default_factory=dict)


Factory = Callable[[Any, BuildContext], Any]
"""Builds a device port (a context manager, not yet entered) from its settings."""


@dataclass(frozen=True)
class DeviceKind:
    role: Role
    settings: type[DeviceSettings]
    build: Factory

    @property
    def name(self) -> str:
        return str(self.settings.model_fields["kind"].default)


class DeviceRegistry:
    """Kinds by role, extra sections, and the defaults that apply when a section names no kind."""

    def __init__(self) -> None:
        self._kinds: dict[Role, dict[str, DeviceKind]] = {role: {} for role in ROLES}
        self._defaults: dict[Role, str] = {}
        self._sections: dict[str, type[Settings]] = {}
        self._model: type[CellConfig] | None = None

    def register(self, role: Role, settings: type[DeviceSettings], build: Factory, *, default: bool = False) -> None:
        """Add a kind. ``settings`` must subclass the role's base and fix ``kind`` with a default.

        Raises:
            ValueError: the kind is already registered for this role, or the model is not fit.
        """
        if not issubclass(settings, _BASES[role]):
            raise ValueError(f"{settings.__name__} must subclass {_BASES[role].__name__} to be a {role} kind")
        kind = DeviceKind(role, settings, build)
        if not isinstance(kind.name, str) or not kind.name:
            raise ValueError(f"{settings.__name__}.kind needs a default naming the kind")
        if kind.name in self._kinds[role]:
            raise ValueError(f"{role} kind {kind.name!r} is registered twice")
        self._kinds[role][kind.name] = kind
        if default:
            self._defaults[role] = kind.name
        self._model = None

    def add_section(self, name: str, model: type[Settings]) -> None:
        """A plug-in's own top-level section (e.g. ``[sim]``), validated by ``model`` (all keys defaulted)."""
        if name in CellConfig.model_fields and name != "sim":
            raise ValueError(f"section [{name}] belongs to the cell")
        self._sections[name] = model
        self._model = None

    def kinds(self, role: Role) -> tuple[str, ...]:
        return tuple(self._kinds[role])

    def kind_of(self, role: Role, settings: DeviceSettings) -> DeviceKind:
        try:
            return self._kinds[role][settings.kind]
        except KeyError:
            raise ConfigError(f"{role}.kind = {settings.kind!r} is not a registered kind") from None

    def build(self, role: Role, settings: DeviceSettings, context: BuildContext) -> Any:
        return self.kind_of(role, settings).build(settings, context)

    # -- configuration ---------------------------------------------------------------------------
    def model(self) -> type[CellConfig]:
        """The configuration model of the registered kinds (built once per change of the registry)."""
        if self._model is None:
            self._model = self._build_model()
        return self._model

    def parse(self, data: dict[str, Any], source: str = "config") -> CellConfig:
        """Validate a mapping (a TOML file's, or a run's snapshot).

        Raises:
            ConfigError: listing every fault with its key path.
        """
        try:
            return self.model().model_validate(data)
        except ValidationError as exc:
            raise ConfigError(f"{source}: invalid configuration:\n" + self._describe(exc)) from None

    def load(self, path: Path | None) -> CellConfig:
        """Read and validate a TOML file; ``None`` gives the defaults (every role's default kind).

        Raises:
            ConfigError: the file is missing, is not TOML, or does not validate.
        """
        if path is None:
            return self.parse({}, source="defaults")
        return self.parse(read_toml(path), source=str(path))

    def _describe(self, exc: ValidationError) -> str:
        lines = []
        for err in exc.errors():
            loc = list(err["loc"])
            if len(loc) >= 2 and loc[0] in self._kinds and loc[1] in self._kinds[loc[0]]:
                del loc[1]  # a discriminated union puts the kind in the path (arm.ur.host): say arm.host
            where = ".".join(str(p) for p in loc) or "(top level)"
            message = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
            lines.append(f"  {where}: {message.removeprefix('Value error, ')}")
        return "\n".join(lines)

    def _build_model(self) -> type[CellConfig]:
        fields: dict[str, Any] = {}
        for role in ROLES:
            kinds = tuple(k.settings for k in self._kinds[role].values())
            if not kinds:
                continue
            union: Any = kinds[0] if len(kinds) == 1 else Annotated[Union[kinds], Field(discriminator="kind")]  # noqa: UP007
            default = self._defaults.get(role)
            fields[role] = (union, self._kinds[role][default].settings.model_validate({}) if default else ...)
        for name, section in self._sections.items():
            fields[name] = (section | None, section())
        defaults = dict(self._defaults)
        known = {role: tuple(self._kinds[role]) for role in ROLES}

        def fill_kinds(data: Any) -> Any:
            """A device section without ``kind`` takes the role's default kind; an unknown kind is named."""
            if not isinstance(data, dict):
                return data
            data = dict(data)
            for role in ROLES:
                section = data.get(role)
                if isinstance(section, dict):
                    if "kind" not in section and role in defaults:
                        data[role] = {"kind": defaults[role], **section}
                    elif "kind" in section and section["kind"] not in known[role]:
                        raise ValueError(f"{role}.kind = {section['kind']!r} is unknown; the kinds are "
                                         f"{', '.join(known[role]) or 'none'}")
            return data

        validators: dict[str, Any] = {"fill_kinds": model_validator(mode="before")(fill_kinds)}
        model: type[CellConfig] = create_model("CellConfig", __base__=CellConfig, __validators__=validators,
                                               **fields)
        return model


