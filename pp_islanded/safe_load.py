"""Open a pandapower JSON net you did not write: :func:`load_net`.

pandapower's JSON reader imports every module a file names (``"_module": ...``) before it
checks the class, and pandas reads a DataFrame whose ``_object`` is a path to a ``.json``
file. :func:`load_net` decodes with pandapower's own decoder (``PPJSONDecoder``) and a
registry class (:class:`SafeRegistry`) that checks the exact module name against
:data:`ALLOWED_MODULES` at the one place a module is about to be imported, in every nested
decode, so no spelling of the file gets around it.
"""

from __future__ import annotations

import importlib
import json
from functools import partial
from inspect import isclass
from pathlib import Path
from typing import Any, ClassVar

from pandapower.auxiliary import pandapowerNet
from pandapower.io_utils import (
    FromSerializable,
    FromSerializableRegistry,
    JSONSerializableClass,
    PPJSONDecoder,
    pp_hook,
)

#: Top-level packages whose modules a net file may name (their submodules too).
ALLOWED_MODULES = (
    "pandapower",
    "pandas",
    "numpy",
    "shapely",
    "geopandas",
    "networkx",
    "pp_islanded",
)

#: Default cap on the size of a file :func:`load_net` reads [bytes] (256 MiB).
MAX_BYTES = 256 * 2**20

_DATAFRAME_KEYS = (("DataFrame", "pandas.core.frame"), ("DataFrame", "pandas"))
_SERIES_KEYS = (("Series", "pandas.core.series"), ("Series", "pandas"))
#: pandapower's decoding handlers (class, module) kept as they are: read, they import
#: nothing the file names and decode nested values with the registry's own hook. A handler
#: a later pandapower adds is not kept: its objects go to ``rest`` and the module check.
_REVIEWED = {
    ("MultiGraph", "networkx"),
    ("SplineCharacteristic", "pandapower.control.util.characteristic"),
    ("LogSplineCharacteristic", "pandapower.control.util.characteristic"),
    ("method", ""),
    ("bool", "numpy"),
    ("array", "numpy"),
    ("GeoDataFrame", "geopandas.geodataframe"),
    ("", "shapely"),
}


class NetFileError(ValueError):
    """A file :func:`load_net` cannot open as a net.

    Attributes:
        kind: ``"file"`` (missing or unreadable), ``"json"`` (not JSON, or nested too
            deeply), ``"net"`` (JSON, but not a pandapower net) or ``"refused"``
            (:class:`UnsafeFileError`).
    """

    def __init__(self, message: str, kind: str):
        super().__init__(message)
        self.kind = kind


class UnsafeFileError(NetFileError):
    """A file refused unread or undecoded: too large, a module that is not allowed, or an
    object given as a path to another file."""

    def __init__(self, message: str):
        super().__init__(message, "refused")


def module_allowed(name: Any) -> bool:
    """True when ``name`` may be imported while decoding a net file.

    Allowed: one of :data:`ALLOWED_MODULES` or a submodule of one (``numpy.linalg``, not
    ``numpyevil``), and ``builtins`` itself (pandapower writes tuples, sets and complex
    numbers with it). Refused: names with an empty, non-ASCII or non-identifier component
    (``numpy..x``) and any dunder component (``numpy.f2py.__main__`` runs a program when
    imported, ``pandas.__init__`` would run the package again).
    """
    if not isinstance(name, str):
        return False
    if name == "builtins":
        return True
    parts = name.split(".")
    if not all(part.isascii() and part.isidentifier() for part in parts):
        return False
    if any(part.startswith("__") and part.endswith("__") for part in parts):
        return False
    return parts[0] in ALLOWED_MODULES


def _is_json_text(obj: Any) -> bool:
    return isinstance(obj, str) and obj.lstrip()[:1] in ("{", "[")


class SafeRegistry(FromSerializableRegistry):
    """pandapower's decoding registry with the module check at the imports.

    Every nested decode (DataFrame cells, arrays, characteristics, serialised pandapower
    objects, nets inside nets) goes through this class too. Refusals are recorded in
    :attr:`refused` as well as raised, so that :func:`load_net` refuses the file even if
    some caller inside pandapower or pandas swallowed the exception. Use it through
    :func:`load_net` (which gives each load its own subclass and list).
    """

    from_serializable = FromSerializable()
    from_serializable.registry = {
        key: method
        for key, method in FromSerializableRegistry.from_serializable.registry.items()
        if key in _REVIEWED
    }
    refused: ClassVar[list[str]] = []

    def __init__(self, obj, d, pp_hook_funct=None, ignore_unknown_objects=False, **kwargs):
        kwargs.update(omit_modules=None, skip_checks=False)
        super().__init__(obj, d, partial(pp_hook, registry_class=type(self)), False, **kwargs)

    def _refuse(self, message: str) -> None:
        type(self).refused.append(message)
        raise UnsafeFileError(message)

    def _import(self) -> Any:
        """The one place a module named by the file is imported, after the check."""
        name = self.module_name
        if not module_allowed(name):
            self._refuse(
                f"it names module {name!r}, which is not one of "
                f"{', '.join(ALLOWED_MODULES)} or a submodule (pandapower would import it)"
            )
        return importlib.import_module(name)

    def _check_text(self) -> None:
        if not _is_json_text(self.obj):
            shown = repr(self.obj)
            shown = shown if len(shown) <= 120 else f"{shown[:50]}...{shown[-60:]}"
            self._refuse(
                f"a {self.class_name} given as {shown}, not as JSON text (pandas would "
                "read a file of that name)"
            )

    @from_serializable.register(*_DATAFRAME_KEYS[0])
    @from_serializable.register(*_DATAFRAME_KEYS[1])
    def DataFrame(self):  # noqa: N802 - pandapower's registry names
        self._check_text()
        return FromSerializableRegistry.DataFrame(self)

    @from_serializable.register(*_SERIES_KEYS[0])
    @from_serializable.register(*_SERIES_KEYS[1])
    def Series(self):  # noqa: N802 - pandapower's registry names
        self._check_text()
        return FromSerializableRegistry.Series(self)

    @from_serializable.register(class_name="pandapowerNet", module_name="pandapower.auxiliary")
    def pandapowerNet(self):  # noqa: N802 - pandapower's registry names
        if isinstance(self.obj, str):  # a net serialised as a string (old files)
            return _older_format(_decode(self.obj, type(self)))
        return FromSerializableRegistry.pandapowerNet(self)

    @from_serializable.register(class_name="function")
    def function(self):
        if self.module_name == "builtins":  # eval, exec, open, ...
            self._refuse(f"it names the built-in function {self.obj!r}")
        module = self._import()
        if not isinstance(self.obj, str) or not hasattr(module, self.obj):
            raise ValueError(f"no function {self.obj!r} in module {self.module_name!r}")
        return getattr(module, self.obj)

    @from_serializable.register()
    def rest(self):
        module = self._import()
        class_ = getattr(module, str(self.class_name), None)
        if isclass(class_) and issubclass(class_, JSONSerializableClass):
            if isinstance(self.obj, str):  # pandapower would decode it with its own registry
                self.obj = _decode(self.obj, type(self))
        return FromSerializableRegistry.rest(self)


def _decode(text: str, registry: type[SafeRegistry]) -> Any:
    return json.loads(text, cls=PPJSONDecoder, registry_class=registry)


def _older_format(obj: Any) -> Any:
    """A net of pandapower's older format (a plain dict, already decoded) as a net."""
    if isinstance(obj, dict) and "bus" in obj and not isinstance(obj, pandapowerNet):
        from pandapower.file_io import from_json_dict

        return from_json_dict(obj)
    return obj


def _read(path: Path, max_bytes: int) -> str:
    if not path.is_file():
        raise NetFileError(f"{path}: no such file", "file")
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise UnsafeFileError(_too_large(path, f"{size:,} bytes", max_bytes))
        with path.open("rb") as stream:
            data = stream.read(max_bytes + 1)
        if len(data) > max_bytes:  # grew since the stat
            raise UnsafeFileError(_too_large(path, f"more than {max_bytes:,} bytes", max_bytes))
        return data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise NetFileError(f"{path}: cannot read the file ({_one_line(err)})", "file") from None


def _too_large(path: Path, size: str, max_bytes: int) -> str:
    return (
        f"{path}: refusing the file: it has {size}, more than the cap of {max_bytes:,} bytes "
        "(max_bytes)"
    )


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def load_net(path: str | Path, *, max_bytes: int = MAX_BYTES) -> pandapowerNet:
    """Read a net saved with ``pandapower.to_json``, safely: the way to open a file you did
    not write.

    Like ``pandapower.from_json`` (format conversion included), except that the file may
    name only modules of :data:`ALLOWED_MODULES` (checked in pandapower's decoder before
    each import, see :func:`module_allowed`), tables must be JSON text (never a path to
    another file), and the file must be at most ``max_bytes`` long.

    Args:
        path: the JSON file.
        max_bytes: the largest file read [bytes]; default :data:`MAX_BYTES` (256 MiB).

    Returns:
        The net.

    Raises:
        UnsafeFileError: the file is too large, names a module that is not allowed (before
            it is imported), or gives a table as a file path.
        NetFileError: missing or unreadable file, not JSON (or nested too deeply), or not
            a pandapower net.
    """
    from pandapower.convert_format import convert_format

    path = Path(path)
    text = _read(path, max_bytes)
    registry = type("SafeRegistry", (SafeRegistry,), {"refused": []})
    try:
        net = _decode(text, registry)
    except UnsafeFileError as err:
        raise UnsafeFileError(f"{path}: refusing the file: {err}") from None
    except RecursionError:
        raise NetFileError(f"{path}: not a JSON file (nested too deeply)", "json") from None
    except json.JSONDecodeError as err:
        kind, what = ("json", "not a JSON file") if err.doc is text else ("net", _NOT_NET)
        raise NetFileError(f"{path}: {what} ({_one_line(err)})", kind) from None
    except Exception as err:  # noqa: BLE001 - pandapower and pandas raise many kinds
        _raise_refused(path, registry)
        message = f"{path}: {_NOT_NET} ({type(err).__name__}: {_one_line(err)})"
        raise NetFileError(message, "net") from None
    _raise_refused(path, registry)
    net = _older_format(net)
    if not isinstance(net, pandapowerNet):
        raise NetFileError(f"{path}: {_NOT_NET} (a {type(net).__name__})", "net")
    try:
        convert_format(net)
    except Exception as err:  # noqa: BLE001
        message = f"{path}: {_NOT_NET} (conversion: {type(err).__name__}: {_one_line(err)})"
        raise NetFileError(message, "net") from None
    return net


_NOT_NET = "not a pandapower net"


def _raise_refused(path: Path, registry: type[SafeRegistry]) -> None:
    if registry.refused:
        raise UnsafeFileError(f"{path}: refusing the file: {registry.refused[0]}")
