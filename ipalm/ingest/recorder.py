# ruff: noqa: UP006, UP007, UP035, UP045, B905
# (runs on Python 3.8: typing.List/Dict/Optional/Callable spellings, and zip() has no strict=)
"""Butler: record robot experiments into folders, one folder per measurement run.

The 2022 "Butler" decorator (``Hartvi/butler``) with its folder format kept and its bugs fixed.
This module is stand-alone: it imports only the Python standard library and runs on Python 3.8
or newer, so it can be copied alone onto a robot computer (``cp recorder.py robot:~/``, then
``from recorder import Butler``). numpy is never imported; numpy values in the caller's data are
recognised by their type's module and converted with their own ``tolist()``/``item()``.

Usage::

    @Butler(keywords=("[INFO]",), data_variables=("self.data",))
    def measure(self):
        ...
        return {"property_name": "mass", "params": {"mean": 0.12, "std": 0.01}, "units": "kg"}

Every call of ``measure`` creates ``experiment_<ts>/mass_<k>/`` with the captured log, the
measurement, the data variables and the registered files; see ``docs/butler.md``.
"""

from __future__ import annotations

import contextlib
import datetime
import enum
import functools
import inspect
import json
import os
import re
import shutil
import sys
import threading
import traceback
import types
import warnings
from pathlib import Path, PurePath
from typing import (
    Any,
    Callable,
    Dict,
    Iterable,
    List,
    Mapping,
    NamedTuple,
    Optional,
    Sequence,
    Set,
    TextIO,
    Tuple,
    TypeVar,
    Union,
    cast,
)

__all__ = [
    "DEFAULT_SESSION_PARENT_DIR",
    "EXPERIMENT_DIR_RE",
    "FILE_FOLDERS",
    "OBJECT_CONTEXT_KEYS",
    "PROPERTY_NAME_KEYS",
    "SETUP_TEMPLATE",
    "TIME_FORMAT",
    "Butler",
    "SetupFileError",
    "UnresolvedVariableError",
    "add_measurement_img",
    "add_measurement_png",
    "add_object_context",
    "add_tmp_files",
    "clear_registrations",
    "to_jsonable",
]

PathArg = Union[str, "os.PathLike[str]"]
F = TypeVar("F", bound=Callable[..., Any])

#: The measurement keys that may hold the property name, tried in this order; the first one whose
#: value is not None names the run folder ``<prop>_<k>``.
PROPERTY_NAME_KEYS = (
    "prop",
    "name",
    "property_name",
    "property",
    "meas_prop",
    "meas_name",
    "measured_property",
    "measurement_property",
    "measured_name",
    "measurement_name",
)
#: The setup file's expected content (``butler/setup.json`` of 2022): element type -> name.
SETUP_TEMPLATE = {
    "arm": "arm_name",
    "gripper": "gripper_name",
    "camera": "camera_model_name",
    "microphone": "microphone_model_name",
    "algorithm": "link_to_repository",
}
#: The subfolders of a run folder that files can be copied into.
FILE_FOLDERS = ("data", "figs", "imgs")
#: The object-context keys of 2022; at least one of them is required.
OBJECT_CONTEXT_KEYS = ("maker", "common_name", "dataset", "dataset_id")
#: Further object-context keys accepted without ``override_recommendation`` (ipalm's extension).
OBJECT_CONTEXT_EXTRA_KEYS = ("category",)
#: Local time, as in 2022: ``experiment_2022_04_29_16_51_04``.
TIME_FORMAT = "%Y_%m_%d_%H_%M_%S"
#: Experiment folder names: the local timestamp, then ``_2``, ``_3`` ... for the same second.
EXPERIMENT_DIR_RE = re.compile(r"^experiment_(\d{4}(?:_\d{2}){5})(?:_(\d+))?$")
#: Where experiments go unless ``session_parent_dir`` is given (relative to the working directory
#: at decoration time).
DEFAULT_SESSION_PARENT_DIR = "experiments"
#: The property part of the folder of a run whose function raised or whose measurement named no
#: usable property.
FAILED_PROP = "failed"

_COLOUR_RE = re.compile(r"\x1b\[[0-9;]*m")
_UNSAFE_NAME_RE = re.compile(r'[\x00-\x1f<>:"/\\|?*]')
_RESERVED_DATA_NAMES = ("measurement", "object_context")
_MISSING = object()


class SetupFileError(OSError, ValueError):
    """The setup file is missing, unreadable or not a JSON object of strings.

    An ``OSError`` (the 2022 code raised ``IOError``) and a ``ValueError`` at once.
    """


class UnresolvedVariableError(LookupError):
    """An ``output_variable_name`` or a data variable could not be found after a run."""


def _now() -> datetime.datetime:
    """The local time (a seam for tests)."""
    return datetime.datetime.now()


# --------------------------------------------------------------------------------------------
# stdout capture


class _Tee:
    """Stand-in for ``sys.stdout``: every write goes through to the stream it replaced, unchanged,
    and is also copied into the capture buffers of the thread that wrote it."""

    def __init__(self, stream: Optional[TextIO]) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        if isinstance(text, str) and not isinstance(self._stream, _Tee):
            buffers = _CAPTURE.buffers.get(threading.get_ident())
            if buffers:
                for buffer in buffers:
                    buffer.append(text)
        if self._stream is None:
            return len(text)
        written = self._stream.write(text)
        return len(text) if written is None else written

    def writelines(self, lines: Iterable[str]) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        if self._stream is not None:
            self._stream.flush()

    def __getattr__(self, name: str) -> Any:
        if name == "_stream":
            raise AttributeError(name)
        return getattr(self._stream, name)


class _StdoutCapture:
    """Captures what each thread prints while it runs a decorated function.

    One ``_Tee`` is swapped into ``sys.stdout`` while at least one run is active and the replaced
    stream is put back after the last one. Writes are sorted by thread, so concurrent runs (of any
    Butler) never see each other's prints, and threads that are not recording print as before.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tee: Optional[_Tee] = None
        self._users = 0
        self.buffers: Dict[int, List[List[str]]] = {}

    def start(self) -> List[str]:
        buffer: List[str] = []
        with self._lock:
            if self._tee is None or sys.stdout is not self._tee:
                self._tee = _Tee(sys.stdout)
                sys.stdout = cast(TextIO, self._tee)
            self._users += 1
            self.buffers.setdefault(threading.get_ident(), []).append(buffer)
        return buffer

    def stop(self, buffer: List[str]) -> str:
        with self._lock:
            ident = threading.get_ident()
            own = self.buffers.get(ident, [])
            for i, candidate in enumerate(own):
                if candidate is buffer:
                    del own[i]
                    break
            if not own:
                self.buffers.pop(ident, None)
            self._users -= 1
            if self._users == 0:
                tee, self._tee = self._tee, None
                # Someone else replaced sys.stdout meanwhile: theirs stays (our tee, if they put
                # it back later, only passes writes through).
                if tee is not None and sys.stdout is cast(TextIO, tee):
                    sys.stdout = cast(TextIO, tee._stream)
        return "".join(buffer)


_CAPTURE = _StdoutCapture()


# --------------------------------------------------------------------------------------------
# registrations for the next run (global, as the 2022 static methods)


class _Pending(NamedTuple):
    context: Optional[Dict[str, str]]
    files: Dict[str, List[Tuple[Path, str]]]
    measurement_img: Optional[Path]


class _Registry:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.contexts: List[Dict[str, str]] = []
        self.files: Dict[str, List[Tuple[Path, str]]] = {f: [] for f in FILE_FOLDERS}
        self.measurement_img: Optional[Path] = None

    def take(self) -> _Pending:
        """Consume what the next run records: one object context (FIFO), all files, the image."""
        with self.lock:
            context = self.contexts.pop(0) if self.contexts else None
            files = self.files
            self.files = {f: [] for f in FILE_FOLDERS}
            img, self.measurement_img = self.measurement_img, None
        return _Pending(context, files, img)

    def clear(self) -> None:
        with self.lock:
            self.contexts = []
            self.files = {f: [] for f in FILE_FOLDERS}
            self.measurement_img = None


_REGISTRY = _Registry()


def add_object_context(
    context: Mapping[str, Optional[str]], override_recommendation: bool = False
) -> None:
    """Queue the measured object's identity for one run (FIFO: each run takes the oldest one).

    ``context`` maps string keys to string values; None values are dropped (the caller's dict is
    not changed). Unless ``override_recommendation``, the keys must be among ``maker``,
    ``common_name``, ``dataset``, ``dataset_id`` and ``category``, and at least one of the first
    four must be present. The context is written to ``data/object_context.json`` of the next run
    of any Butler in this process. Thread-safe.
    """
    if not isinstance(context, Mapping):
        raise TypeError(
            "add_object_context: context must be a dict like "
            '{"common_name": "banana", "dataset": "ycb", "dataset_id": "011_banana"}, '
            f"got {type(context).__name__}"
        )
    cleaned: Dict[str, str] = {}
    for key, value in context.items():
        if not isinstance(key, str):
            raise TypeError(f"add_object_context: key {key!r} is not a string")
        if value is None:
            continue
        if not isinstance(value, str):
            raise TypeError(
                f"add_object_context: the value of {key!r} must be a string, "
                f"got {type(value).__name__} {value!r}"
            )
        cleaned[key] = value
    if override_recommendation:
        if not cleaned:
            raise ValueError("add_object_context: the context has no (non-None) entries")
    else:
        allowed = OBJECT_CONTEXT_KEYS + OBJECT_CONTEXT_EXTRA_KEYS
        unknown = [key for key in cleaned if key not in allowed]
        if unknown:
            raise ValueError(
                f"add_object_context: unknown key(s) {unknown}; the keys are {list(allowed)} "
                "(pass override_recommendation=True to record other keys)"
            )
        if not any(key in cleaned for key in OBJECT_CONTEXT_KEYS):
            raise ValueError(
                f"add_object_context: the context needs at least one of {list(OBJECT_CONTEXT_KEYS)}"
                " (with non-None values), e.g. "
                '{"dataset": "ycb", "dataset_id": "011_banana"} or {"maker": "ikea", '
                '"common_name": "hard_yellow_sponge"}'
            )
    with _REGISTRY.lock:
        _REGISTRY.contexts.append(cleaned)


def add_tmp_files(
    file_paths: Union[PathArg, Sequence[PathArg]],
    tmp_file_folder: str = "data",
    target_names: Union[str, Sequence[str], None] = None,
) -> None:
    """Copy files into ``<prop>_<k>/<tmp_file_folder>/`` of the next run of any Butler.

    ``tmp_file_folder`` is one of ``data``, ``figs``, ``imgs``. The files must exist now (they are
    copied when the run ends). ``target_names`` renames them (one per file; default: the file's
    own name). Calls add up until the next run consumes them all, names included. Thread-safe.
    """
    if tmp_file_folder not in FILE_FOLDERS:
        raise ValueError(
            f"add_tmp_files: tmp_file_folder must be one of {list(FILE_FOLDERS)}, "
            f"got {tmp_file_folder!r}"
        )
    paths = _path_list(file_paths, "add_tmp_files: file_paths")
    if target_names is None:
        names = [path.name for path in paths]
    else:
        names = _str_list(target_names, "add_tmp_files: target_names")
        if len(names) != len(paths):
            raise ValueError(
                f"add_tmp_files: {len(names)} target name(s) for {len(paths)} file(s); "
                "give one target name per file"
            )
    for path in paths:
        if not path.is_file():
            raise FileNotFoundError(f"add_tmp_files: {str(path)!r} is not an existing file")
    for name in names:
        _check_file_name(name, "add_tmp_files: target name")
    if len(set(names)) != len(names):
        raise ValueError(f"add_tmp_files: target names repeat: {names}")
    with _REGISTRY.lock:
        pending = _REGISTRY.files[tmp_file_folder]
        taken = {name for _, name in pending}
        clash = [name for name in names if name in taken]
        if clash:
            raise ValueError(
                f"add_tmp_files: {clash} already registered for {tmp_file_folder}/ of the next run"
            )
        pending.extend(zip(paths, names))


def add_measurement_img(path: PathArg) -> None:
    """Register the measurement's image; the next run copies it to ``data/img.<suffix>``.

    The file must exist. Only one image per run: a second registration before a run consumed
    the first raises ValueError. Global and thread-safe like ``add_tmp_files``.
    """
    img = Path(os.path.abspath(os.fspath(path)))
    if not img.is_file():
        raise FileNotFoundError(f"add_measurement_img: {str(img)!r} is not an existing file")
    with _REGISTRY.lock:
        if _REGISTRY.measurement_img is not None:
            raise ValueError(
                "add_measurement_img: an image is already registered for the next run: "
                f"{str(_REGISTRY.measurement_img)!r}"
            )
        _REGISTRY.measurement_img = img


def add_measurement_png(png_path: PathArg) -> None:
    """The 2022 name of ``add_measurement_img`` (any suffix is accepted)."""
    add_measurement_img(png_path)


def clear_registrations() -> None:
    """Forget every pending object context, tmp file and measurement image (e.g. after an abort)."""
    _REGISTRY.clear()


# --------------------------------------------------------------------------------------------
# JSON


def to_jsonable(value: Any, label: str = "value") -> Any:
    """Convert ``value`` into plain JSON data (dict, list, str, int, float, bool, None).

    numpy arrays become lists and numpy scalars Python numbers (duck-typed: ``tolist()``); tuples
    and sets become lists; paths strings; dates ISO strings; enums their value; other objects
    their ``__dict__``. NaN and infinities stay floats (``json`` writes them as ``NaN`` and
    ``Infinity``, as the 2022 files have them). Anything else raises TypeError naming ``label``
    and the key path, e.g. ``data variable 'self.data' at ['gripper'][2]``.
    """
    return _jsonable(value, label, [], set())


def _where(label: str, path: List[str]) -> str:
    return f"{label} at {''.join(path)}" if path else label


def _jsonable(value: Any, label: str, path: List[str], active: Set[int]) -> Any:
    if value is None or isinstance(value, (str, bool)):
        return value
    module = type(value).__module__ or ""
    if module == "numpy" or module.startswith("numpy."):
        if callable(getattr(value, "tolist", None)):
            converted = value.tolist()
        elif callable(getattr(value, "item", None)):
            converted = value.item()
        else:
            raise TypeError(
                f"cannot write {_where(label, path)} as JSON: "
                f"numpy {type(value).__name__} has no tolist()/item()"
            )
        if type(converted) is type(value):
            raise TypeError(
                f"cannot write {_where(label, path)} as JSON: "
                f"numpy {type(value).__name__} does not convert to Python data"
            )
        return _jsonable(converted, label, path, active)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    if isinstance(value, enum.Enum):
        return _jsonable(value.value, label, path, active)
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, (datetime.date, datetime.time)):
        return value.isoformat()
    tolist = getattr(value, "tolist", None)
    if callable(tolist) and not isinstance(value, (Mapping, list, tuple, set, frozenset)):
        return _jsonable(tolist(), label, path, active)  # array-likes: torch, jax, pandas ...
    if isinstance(value, (Mapping, list, tuple, set, frozenset)) or _has_plain_dict(value):
        if id(value) in active:
            raise ValueError(f"cannot write {_where(label, path)} as JSON: circular reference")
        active.add(id(value))
        try:
            return _container(value, label, path, active)
        finally:
            active.discard(id(value))
    raise TypeError(
        f"cannot write {_where(label, path)} as JSON: object of type "
        f"{type(value).__module__}.{type(value).__qualname__} is not JSON serialisable "
        "(convert it to a dict, list, number or string first)"
    )


def _has_plain_dict(value: Any) -> bool:
    return (
        hasattr(value, "__dict__")
        and not callable(value)
        and not isinstance(value, (types.ModuleType, type))
    )


def _container(value: Any, label: str, path: List[str], active: Set[int]) -> Any:
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, label, [*path, f"[{i}]"], active) for i, v in enumerate(value)]
    if isinstance(value, (set, frozenset)):
        items = list(value)
        with contextlib.suppress(TypeError):
            items.sort()
        return [_jsonable(v, label, [*path, f"[{i}]"], active) for i, v in enumerate(items)]
    mapping = value if isinstance(value, Mapping) else vars(value)
    out: Dict[Any, Any] = {}
    for key, item in mapping.items():
        step = [*path, f"[{key!r}]"]
        json_key = key
        key_module = type(key).__module__ or ""
        if key_module == "numpy" or key_module.startswith("numpy."):
            json_key = key.item()
        if not (json_key is None or isinstance(json_key, (str, int, float, bool))):
            raise TypeError(
                f"cannot write {_where(label, step)} as JSON: the key {key!r} is a "
                f"{type(key).__name__}; JSON keys are strings"
            )
        out[json_key] = _jsonable(item, label, step, active)
    return out


def _dumps(value: Any, label: str) -> str:
    return json.dumps(to_jsonable(value, label)) + "\n"


# --------------------------------------------------------------------------------------------
# small helpers


def _check_file_name(name: str, what: str) -> None:
    if (
        not isinstance(name, str)
        or not name
        or name in (".", "..")
        or name.startswith(".")
        or name != name.strip()
        or name.endswith(".")
        or _UNSAFE_NAME_RE.search(name)
    ):
        raise ValueError(
            f"{what} {name!r} cannot be a file name (no path separators, control characters, "
            'characters <>:"|?*, leading dot or surrounding spaces)'
        )


def _str_list(value: Union[str, Sequence[str]], what: str) -> List[str]:
    items = [value] if isinstance(value, str) else list(value)
    for item in items:
        if not isinstance(item, str):
            raise TypeError(f"{what}: {item!r} is not a string")
    return items


def _path_list(value: Union[PathArg, Sequence[PathArg]], what: str) -> List[Path]:
    if isinstance(value, (str, os.PathLike)):
        items: List[Any] = [value]
    else:
        items = list(value)
    paths = []
    for item in items:
        if not isinstance(item, (str, os.PathLike)):
            raise TypeError(f"{what}: {item!r} is not a path")
        paths.append(Path(os.path.abspath(os.fspath(item))))
    return paths


def _write_new(path: Path, text: str) -> None:
    """Write a file that must not exist yet (a clash is an error, never a silent overwrite)."""
    with open(path, "x", encoding="utf-8", errors="backslashreplace") as fp:
        fp.write(text)


def _append(path: Path, text: str) -> None:
    with open(path, "a", encoding="utf-8", errors="backslashreplace") as fp:
        fp.write(text)


def _copy_new(source: Path, target: Path) -> None:
    if os.path.lexists(target):
        raise FileExistsError(
            f"cannot copy {str(source)!r}: {str(target)!r} already exists "
            "(two files with one name?)"
        )
    shutil.copy2(source, target)


def _error_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _traceback_text(exc: BaseException) -> str:
    return "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))


def _read_setup(setup_file: Path) -> Dict[str, str]:
    expected = (
        "Expected a JSON object of strings mapping each setup element type to its name, e.g. "
        f'{json.dumps(SETUP_TEMPLATE)}; leave a field empty ("") if you do not use it.'
    )
    try:
        with open(setup_file, encoding="utf-8") as fp:
            text = fp.read()
    except OSError as exc:
        raise SetupFileError(
            f"cannot read the setup file {str(setup_file)!r} ({exc.strerror or exc}). {expected}"
        ) from exc
    try:
        setup = json.loads(text)
    except ValueError as exc:
        raise SetupFileError(
            f"the setup file {str(setup_file)!r} is not valid JSON ({exc}). {expected}"
        ) from exc
    if not isinstance(setup, dict) or not setup:
        kind = "an empty object" if isinstance(setup, dict) else f"a JSON {type(setup).__name__}"
        raise SetupFileError(f"the setup file {str(setup_file)!r} holds {kind}. {expected}")
    bad = [key for key, value in setup.items() if not isinstance(value, str)]
    if bad:
        raise SetupFileError(
            f"the setup file {str(setup_file)!r} has non-string values for {bad}. {expected}"
        )
    return cast(Dict[str, str], setup)


# --------------------------------------------------------------------------------------------
# where the measurement and the data variables come from

Reader = Callable[[Tuple[Any, ...], Dict[str, Any], Any], Any]


class _Source:
    """One place to read a value from after a run: ``self.<path>``, a module global
    ``<name>.<path>``, a callable ``(args, kwargs, return_value)``, or a fixed object."""

    def __init__(self, label: str, kind: str, parts: Sequence[str] = (), obj: Any = None) -> None:
        self.label = label
        self.kind = kind
        self.parts = tuple(parts)
        self.obj = obj

    @classmethod
    def parse(cls, spec: Any, what: str) -> _Source:
        if isinstance(spec, str):
            parts = spec.split(".")
            if not all(part.isidentifier() for part in parts):
                raise ValueError(
                    f"{what} {spec!r} is not a name or a dotted attribute path such as "
                    "'self.data' or 'module_global.attr' (Butler never evaluates code)"
                )
            if parts[0] == "self":
                return cls(spec, "self", parts[1:])
            return cls(spec, "global", parts)
        if callable(spec):
            return cls(getattr(spec, "__name__", repr(spec)), "call", obj=spec)
        return cls(f"<{type(spec).__name__}>", "value", obj=spec)

    def resolve(
        self, func: Callable[..., Any], args: Tuple[Any, ...], kwargs: Any, ret: Any
    ) -> Any:
        if self.kind == "call":
            return self.obj(args, kwargs, None if ret is _MISSING else ret)
        if self.kind == "value":
            return self.obj
        if self.kind == "self":
            if not args:
                raise UnresolvedVariableError(
                    f"{self.label!r}: {_name(func)} was called without a positional argument, "
                    "so there is no 'self' to read from"
                )
            obj = args[0]
            return self._walk(obj, self.parts, "self")
        inner = inspect.unwrap(func)
        namespace = getattr(inner, "__globals__", None)
        if namespace is None:
            module = sys.modules.get(getattr(inner, "__module__", "") or "")
            namespace = vars(module) if module is not None else {}
        if self.parts[0] not in namespace:
            raise UnresolvedVariableError(
                f"{self.label!r}: no global {self.parts[0]!r} in module "
                f"{namespace.get('__name__', '?')!r} (the module of {_name(func)})"
            )
        return self._walk(namespace[self.parts[0]], self.parts[1:], self.parts[0])

    def _walk(self, obj: Any, parts: Sequence[str], start: str) -> Any:
        done = start
        for part in parts:
            try:
                obj = getattr(obj, part)
            except AttributeError as exc:
                raise UnresolvedVariableError(
                    f"{self.label!r}: {done} ({type(obj).__name__}) has no attribute {part!r}"
                ) from exc
            done = f"{done}.{part}"
        return obj


def _name(func: Callable[..., Any]) -> str:
    return str(getattr(func, "__qualname__", None) or getattr(func, "__name__", repr(func)))


def _parse_data_variables(spec: Any) -> List[Tuple[str, _Source]]:
    if isinstance(spec, (str, Mapping)) or callable(spec):
        items: List[Any] = [spec]
    else:
        items = list(spec)
    parsed: List[Tuple[str, _Source]] = []
    for item in items:
        if isinstance(item, str):
            source = _Source.parse(item, "data variable")
            name = item[len("self.") :] if item.startswith("self.") else item
            parsed.append((name, source))
        elif isinstance(item, Mapping):
            for key, value in item.items():
                if not isinstance(key, str):
                    raise TypeError(f"data_variables: the name {key!r} is not a string")
                kind = "call" if callable(value) else "value"
                parsed.append((key, _Source(key, kind, obj=value)))
        elif callable(item):
            name = getattr(item, "__name__", "")
            if not name.isidentifier():
                raise ValueError(
                    f"data_variables: {item!r} has no usable name; "
                    "pass it as {'name': callable} instead"
                )
            parsed.append((name, _Source.parse(item, "data variable")))
        else:
            raise TypeError(
                "data_variables: each item is a name ('self.data', 'a_global'), a callable or a "
                f"dict name -> value, got {type(item).__name__}"
            )
    names = [name for name, _ in parsed]
    for name in names:
        _check_file_name(name + ".json", "data variable file")
        if name in _RESERVED_DATA_NAMES:
            raise ValueError(f"data_variables: {name!r} is reserved for Butler's own data/*.json")
    if len(set(names)) != len(names):
        raise ValueError(f"data_variables: the file names repeat: {names}")
    return parsed


def _measurement_dict(obj: Any, source: str) -> Dict[Any, Any]:
    if isinstance(obj, Mapping):
        return dict(obj)
    if _has_plain_dict(obj):
        return dict(vars(obj))
    raise TypeError(
        f"the measurement ({source}) must be a dict or an object with attributes (__dict__), "
        f"got {type(obj).__name__} {obj!r:.80}"
    )


def _property_name(measurement: Mapping[Any, Any]) -> str:
    for key in PROPERTY_NAME_KEYS:
        value = measurement.get(key)
        if value is None:
            continue
        if not isinstance(value, str):
            raise TypeError(
                f"the measurement's property name (key {key!r}) must be a string, "
                f"got {type(value).__name__} {value!r:.80}"
            )
        _check_file_name(value, f"the measurement's property name (key {key!r})")
        return value
    raise ValueError(
        "the measurement has no property name: give one of the keys "
        f"{list(PROPERTY_NAME_KEYS)} a string value (the first non-None one is used)"
    )


# --------------------------------------------------------------------------------------------
# the decorator


class Butler:
    """A decorator that records every call of the decorated function as one measurement run.

    Parameters (the 2022 names and meaning):

    - ``keywords``: a string or strings; the lines of the captured stdout containing any of them
      go to the run's ``log.txt`` (all lines when empty).
    - ``keep_keywords``: keep the keywords in those lines (else they are removed and the line
      trimmed).
    - ``setup_file``: the setup JSON, read now: ``{"arm": ..., "gripper": ..., "camera": ...,
      "microphone": ..., "algorithm": ...}``, a non-empty object of strings (SetupFileError
      otherwise). A relative path is relative to the working directory.
    - ``read_return``: the measurement is the return value (``[0]`` of a returned tuple).
    - ``session_parent_dir``: where experiment folders go (default ``./experiments``, created
      when needed).
    - ``output_variable_name``: where to read the measurement instead of the return value (takes
      precedence when given): ``"self.attr.path"`` (on the first positional argument),
      ``"global_name.attr"`` (in the decorated function's module), a callable
      ``(args, kwargs, return_value)``, or a dict (the measurement itself, read after the call).
    - ``data_variables``: values dumped to ``data/<name>.json`` after each call: names resolved
      as above (``"self.data"`` -> ``data.json``), callables (their ``__name__``), or dicts
      ``name -> value`` (a callable value is called with ``(args, kwargs, return_value)``).
    - ``img_files``, ``fig_files``, ``data_files``: files copied into ``imgs/``, ``figs/``,
      ``data/`` after every call (they may be written by the call itself).
    - ``ignore_colours``: strip ANSI colour codes from the logs (the terminal still gets them).
    - ``create_new_exp_on_run``: a new experiment folder per call instead of one now.

    The experiment folder is ``experiment_YYYY_MM_DD_HH_MM_SS`` in local time, with ``_2``,
    ``_3`` ... appended when the name is taken. Each call makes ``<prop>_<k>/`` in it (``k`` = the
    number of ``<prop>_<digits>`` folders already there) with ``log.txt``, ``status.json``,
    ``data/``, ``imgs/`` and ``figs/``. Calls of one decorated function are serialised by a lock.
    An exception of the function is recorded (``status.json`` "failed") and re-raised as is; a
    failure to record (say an unserialisable data variable) is recorded and raised after the call.
    """

    add_object_context = staticmethod(add_object_context)
    add_tmp_files = staticmethod(add_tmp_files)
    add_measurement_img = staticmethod(add_measurement_img)
    add_measurement_png = staticmethod(add_measurement_png)
    clear_registrations = staticmethod(clear_registrations)

    def __init__(
        self,
        keywords: Union[str, Sequence[str]] = (),
        keep_keywords: bool = True,
        setup_file: PathArg = "setup.json",
        read_return: bool = True,
        session_parent_dir: Optional[PathArg] = None,
        output_variable_name: Union[str, Reader, Mapping[str, Any], None] = None,
        data_variables: Union[str, Reader, Mapping[str, Any], Sequence[Any]] = (),
        img_files: Union[PathArg, Sequence[PathArg]] = (),
        fig_files: Union[PathArg, Sequence[PathArg]] = (),
        data_files: Union[PathArg, Sequence[PathArg]] = (),
        ignore_colours: bool = True,
        create_new_exp_on_run: bool = False,
    ) -> None:
        self.keywords = tuple(_str_list(keywords, "Butler: keywords"))
        if "" in self.keywords:
            raise ValueError("Butler: an empty keyword would match every line")
        self.keep_keywords = keep_keywords
        self.read_return = read_return
        self.ignore_colours = ignore_colours
        self.create_new_exp_on_run = create_new_exp_on_run
        self.output_variable_name = output_variable_name
        if output_variable_name is None or output_variable_name == "":
            if not read_return:
                raise ValueError(
                    "Butler: read_return=False needs output_variable_name "
                    "(e.g. 'self.measurement') to say where the measurement is"
                )
            self._output: Optional[_Source] = None
        else:
            self._output = _Source.parse(output_variable_name, "output_variable_name")
        self.data_variables = _parse_data_variables(data_variables)
        self.files: Dict[str, List[Path]] = {
            "imgs": _path_list(img_files, "Butler: img_files"),
            "figs": _path_list(fig_files, "Butler: fig_files"),
            "data": _path_list(data_files, "Butler: data_files"),
        }
        for folder, paths in self.files.items():
            names = [path.name for path in paths]
            if len(set(names)) != len(names):
                raise ValueError(f"Butler: the {folder} files share names: {names}")
        self.setup_file = Path(os.path.abspath(os.fspath(setup_file)))
        self.setup = _read_setup(self.setup_file)
        parent = DEFAULT_SESSION_PARENT_DIR if session_parent_dir is None else session_parent_dir
        self.session_parent_dir = Path(os.path.abspath(os.fspath(parent)))
        self._lock = threading.Lock()
        #: The number of recorded calls (failed ones included).
        self.counter = 0
        #: The folder of the most recent run (None before the first call).
        self.last_run_dir: Optional[Path] = None
        #: The current experiment folder (None until the first call with create_new_exp_on_run).
        self.experiment_dir: Optional[Path] = None
        if not create_new_exp_on_run:
            self.experiment_dir = self._new_experiment()

    def __call__(self, func: F) -> F:
        """Wrap ``func``: each call runs it, records the run and returns its result unchanged."""
        if not callable(func):
            raise TypeError(f"Butler decorates functions, got {type(func).__name__}")
        lock = threading.RLock()  # one per decorated function: its calls are serialised

        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            with lock:
                return self._run(func, args, kwargs)

        return cast(F, wrapper)

    # -- experiment and run folders ------------------------------------------------------------

    def _new_experiment(self) -> Path:
        self.session_parent_dir.mkdir(parents=True, exist_ok=True)
        now = _now()
        stamp = now.strftime(TIME_FORMAT)
        n = 1
        while True:
            name = f"experiment_{stamp}" if n == 1 else f"experiment_{stamp}_{n}"
            path = self.session_parent_dir / name
            try:
                path.mkdir()
                break
            except FileExistsError:
                n += 1
        _write_new(path / "log.txt", "")
        _write_new(path / "setup.json", json.dumps(self.setup) + "\n")
        _write_new(path / f"timestamp_{stamp}", now.astimezone().isoformat() + "\n")
        with self._lock:
            self.experiment_dir = path
        return path

    def _make_run_dir(self, experiment: Path, prop: str) -> Path:
        pattern = re.compile(re.escape(prop) + r"_\d+")
        with self._lock:
            k = sum(
                1
                for entry in os.listdir(experiment)
                if pattern.fullmatch(entry) and (experiment / entry).is_dir()
            )
            while True:
                run_dir = experiment / f"{prop}_{k}"
                try:
                    run_dir.mkdir()
                    break
                except FileExistsError:
                    k += 1
        for folder in FILE_FOLDERS:
            (run_dir / folder).mkdir()
        return run_dir

    # -- one call ------------------------------------------------------------------------------

    def _run(self, func: Callable[..., Any], args: Tuple[Any, ...], kwargs: Dict[str, Any]) -> Any:
        if self.create_new_exp_on_run:
            experiment = self._new_experiment()
        else:
            assert self.experiment_dir is not None
            experiment = self.experiment_dir
        captured = ""
        buffer = _CAPTURE.start()
        try:
            try:
                result = func(*args, **kwargs)
            finally:
                captured = _CAPTURE.stop(buffer)
        except BaseException as exc:
            try:
                self._record(experiment, func, args, kwargs, captured, _MISSING, exc)
            except Exception as record_exc:  # never hide the function's own exception
                warnings.warn(
                    f"Butler could not record the failed run of {_name(func)}: "
                    f"{_error_line(record_exc)}",
                    RuntimeWarning,
                    stacklevel=2,
                )
            raise
        self._record(experiment, func, args, kwargs, captured, result, None)
        return result

    def _measurement(
        self, func: Callable[..., Any], args: Tuple[Any, ...], kwargs: Dict[str, Any], result: Any
    ) -> Dict[Any, Any]:
        if self._output is not None:
            value = self._output.resolve(func, args, kwargs, result)
            return _measurement_dict(value, f"output_variable_name {self._output.label!r}")
        value = result[0] if isinstance(result, tuple) and result else result
        return _measurement_dict(value, f"the return value of {_name(func)}")

    def _keyword_lines(self, text: str) -> str:
        kept = []
        for line in text.splitlines():
            if self.keywords and not any(keyword in line for keyword in self.keywords):
                continue
            if self.keywords and not self.keep_keywords:
                for keyword in self.keywords:
                    line = line.replace(keyword, "")
                line = line.strip()
            kept.append(line + "\n")
        return "".join(kept)

    def _record(
        self,
        experiment: Path,
        func: Callable[..., Any],
        args: Tuple[Any, ...],
        kwargs: Dict[str, Any],
        captured: str,
        result: Any,
        exc: Optional[BaseException],
    ) -> None:
        """Write the run folder; raise the first recording error (only when ``exc`` is None)."""
        text = _COLOUR_RE.sub("", captured) if self.ignore_colours else captured
        errors: List[BaseException] = []
        measurement: Optional[Dict[Any, Any]] = None
        prop = FAILED_PROP
        if exc is None:
            try:
                measurement = self._measurement(func, args, kwargs, result)
                prop = _property_name(measurement)
            except Exception as err:
                errors.append(err)
        pending = _REGISTRY.take()
        run_dir: Optional[Path] = None
        try:
            run_dir = self._make_run_dir(experiment, prop)
            self._write_run(run_dir, func, args, kwargs, result, measurement, pending, errors)
        except Exception as err:
            errors.append(err)

        primary = exc if exc is not None else (errors[0] if errors else None)
        others = [e for e in errors if e is not primary]
        trace = _traceback_text(primary) if primary is not None else ""
        with self._lock:
            _append(experiment / "log.txt", text + trace)
            self.counter += 1
            if run_dir is not None:
                self.last_run_dir = run_dir
        if run_dir is not None:
            _write_new(run_dir / "log.txt", self._keyword_lines(text) + trace)
            status: Dict[str, Any] = {"status": "ok"}
            if primary is not None:
                status = {"status": "failed", "error": _error_line(primary), "traceback": trace}
                if others:
                    status["other_errors"] = [_error_line(e) for e in others]
            _write_new(run_dir / "status.json", json.dumps(status) + "\n")
        if exc is None and errors:
            raise errors[0]

    def _write_run(
        self,
        run_dir: Path,
        func: Callable[..., Any],
        args: Tuple[Any, ...],
        kwargs: Dict[str, Any],
        result: Any,
        measurement: Optional[Dict[Any, Any]],
        pending: _Pending,
        errors: List[BaseException],
    ) -> None:
        """Write everything of a run that can be written, collecting errors instead of stopping."""
        data = run_dir / "data"

        def attempt(step: Callable[[], None]) -> None:
            try:
                step()
            except Exception as err:
                errors.append(err)

        if measurement is not None:
            attempt(
                lambda: _write_new(data / "measurement.json", _dumps(measurement, "measurement"))
            )
        for name, source in self.data_variables:

            def dump(name: str = name, source: _Source = source) -> None:
                value = source.resolve(func, args, kwargs, result)
                text = _dumps(value, f"data variable {source.label!r}")
                _write_new(data / f"{name}.json", text)

            attempt(dump)
        if pending.context is not None:
            context = pending.context
            attempt(lambda: _write_new(data / "object_context.json", _dumps(context, "context")))
        if pending.measurement_img is not None:
            img = pending.measurement_img
            attempt(lambda: _copy_new(img, data / ("img" + img.suffix.lower())))
        for folder, paths in self.files.items():
            for path in paths:
                attempt(functools.partial(_copy_new, path, run_dir / folder / path.name))
        for folder, pairs in pending.files.items():
            for path, target in pairs:
                attempt(functools.partial(_copy_new, path, run_dir / folder / target))
