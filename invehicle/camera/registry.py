"""``open_camera(spec)``: one spec string picks a frame source, like a bus spec picks a bus.

``SCHEME:TARGET[,key=value...]``:

- ``folder:DIR`` - a folder of ``<capture_ns>.jpg`` (a drive's ``frames/``); options
  ``realtime=true`` (pace on the original timing), ``speed=2.0`` (with realtime).
- ``video:FILE`` - a video with a ``frames.csv`` of capture times beside it; options
  ``frames_csv=PATH``, ``realtime``, ``speed``.
- ``device:N`` - a live camera through OpenCV; options ``width``, ``height``, ``fps``.
- ``zmq:ENDPOINT`` - the network stream the simulated plant and ``invehicle replay`` publish
  (``zmq:tcp://127.0.0.1:5560``).

The registry maps each scheme to ``"module:Class"`` and imports only the one asked for, so
OpenCV or ZeroMQ problems surface when (and only when) that source is used. A class may offer
``from_spec(target, **options)``; otherwise it is called as ``Class(target, **options)``, or
with ``"scheme:target"`` for the schemes in :data:`WHOLE_SPEC` (the stream parses its own).
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field

from ..errors import ConfigError
from .frame import CameraSource

__all__ = ["SOURCES", "WHOLE_SPEC", "CameraSpec", "parse_camera_spec", "open_camera"]

SOURCES: dict[str, str] = {
    "folder": "invehicle.camera.folder:FolderSource",
    "video": "invehicle.camera.video:VideoSource",
    "device": "invehicle.camera.device:DeviceSource",
    "zmq": "invehicle.camera.stream:FrameSubscriber",
}
# Schemes whose class parses its own spec grammar: it gets "scheme:target", not the target.
WHOLE_SPEC = frozenset({"zmq"})


@dataclass(frozen=True)
class CameraSpec:
    scheme: str
    target: str
    options: dict[str, object] = field(default_factory=dict)

    def __str__(self) -> str:
        opts = "".join(f",{k}={v}" for k, v in self.options.items())
        return f"{self.scheme}:{self.target}{opts}"


def parse_camera_spec(spec: str) -> CameraSpec:
    """Split ``spec``; a ConfigError names what is wrong (the target may contain ':')."""
    scheme, sep, rest = spec.strip().partition(":")
    if not sep or scheme not in SOURCES:
        raise ConfigError(f"camera spec {spec!r}: expected SCHEME:TARGET with a scheme of "
                          f"{', '.join(SOURCES)}")
    target, *pairs = rest.split(",")
    if not target:
        raise ConfigError(f"camera spec {spec!r}: nothing after {scheme}:")
    options: dict[str, object] = {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"camera spec {spec!r}: option {pair!r} is not key=value")
        options[key.strip()] = _value(value.strip())
    return CameraSpec(scheme, target, options)


def open_camera(spec: str | CameraSpec, **options: object) -> CameraSource:
    """Open the source ``spec`` names; keyword ``options`` add to (and win over) the spec's."""
    parsed = spec if isinstance(spec, CameraSpec) else parse_camera_spec(spec)
    cls = _load(parsed)
    merged = {**parsed.options, **options}
    factory = getattr(cls, "from_spec", cls)
    target = f"{parsed.scheme}:{parsed.target}" if parsed.scheme in WHOLE_SPEC else parsed.target
    try:
        inspect.signature(factory).bind(target, **merged)
    except TypeError as exc:
        raise ConfigError(f"camera spec {parsed}: {exc}") from None
    return factory(target, **merged)


def _load(spec: CameraSpec) -> type:
    module_name, _, class_name = SOURCES[spec.scheme].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"camera spec {spec}: the {spec.scheme} source ({module_name}) cannot "
                          f"be loaded: {exc}") from exc
    try:
        return getattr(module, class_name)
    except AttributeError:
        raise ConfigError(f"camera spec {spec}: {module_name} has no {class_name} "
                          f"(the {spec.scheme} source is not available in this build)") from None


def _value(text: str) -> object:
    if text.lower() in ("true", "yes", "on"):
        return True
    if text.lower() in ("false", "no", "off"):
        return False
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text
