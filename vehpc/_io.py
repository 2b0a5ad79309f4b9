"""Results on disk: `save` and `load`, without pickle.

A file is a NumPy `.npz` archive: every array of the saved object under its
own name (`a0`, `a1`, ...), and a JSON header (`header`, a string array)
holding the format's name and version, the vehpc, JAX and NumPy versions that
wrote it, and the object's structure:

- a vehpc (or diffrax) `eqx.Module` as `{"module": "vehpc._gpc.GPCResult",
  "fields": {...}}`, each field encoded in turn;
- an array as `{"array": "a3", "kind": "jax" | "numpy"}` (dtype and shape are
  the stored array's; a JAX PRNG key as its key data and implementation);
- tuples, lists and string-keyed dicts as `{"tuple": [...]}`, `{"list":
  [...]}`, `{"dict": {...}}`, and dicts with other keys (the pairs of
  `SobolIndices.second`) as `{"items": [[key, value], ...]}` (format version
  2); `None`, booleans, integers, strings and floats (`{"float": "nan"}` for
  the non-finite) as themselves.

Loading reads the archive with `allow_pickle=False` and rebuilds each module
field by field, without calling its `__init__`: nothing is executed but the
construction of vehpc's and diffrax's own classes, found by name in their
own packages. Functions (a model of your own, a `qoi.Function`) cannot be
saved: `save` names the field that holds one.
"""

import dataclasses
import importlib
import json
import math
import os
import pathlib

import equinox as eqx
import jax
import numpy as np

FORMAT = "vehpc-result"
VERSION = 2
# Packages whose modules a file may name.
_PACKAGES = ("vehpc", "diffrax")


class _Writer:
    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}

    def array(self, x, kind: str) -> dict:
        name = f"a{len(self.arrays)}"
        self.arrays[name] = np.asarray(x)
        return {"array": name, "kind": kind}

    def encode(self, x, where: str):
        if x is None or isinstance(x, (bool, str)):
            return x
        if isinstance(x, (int, np.integer)):
            return int(x)
        if isinstance(x, (float, np.floating)):
            x = float(x)
            return x if math.isfinite(x) else {"float": repr(x)}
        if isinstance(x, jax.core.Tracer):
            raise TypeError(f"{where} is traced: save a result outside jax.jit/grad")
        if isinstance(x, jax.Array) and jax.dtypes.issubdtype(
            x.dtype, jax.dtypes.prng_key
        ):
            impl = str(jax.random.key_impl(x))
            return {**self.array(jax.random.key_data(x), "key"), "impl": impl}
        if isinstance(x, (jax.Array, np.ndarray, np.generic)):
            kind = "jax" if isinstance(x, jax.Array) else "numpy"
            return self.array(x, kind)
        if isinstance(x, tuple):
            return {"tuple": [self.encode(v, f"{where}[{i}]") for i, v in enumerate(x)]}
        if isinstance(x, list):
            return {"list": [self.encode(v, f"{where}[{i}]") for i, v in enumerate(x)]}
        if isinstance(x, dict):
            if all(isinstance(k, str) for k in x):
                return {
                    "dict": {k: self.encode(v, f"{where}[{k!r}]") for k, v in x.items()}
                }
            return {
                "items": [
                    [self.encode(k, f"{where} key"), self.encode(v, f"{where}[{k!r}]")]
                    for k, v in x.items()
                ]
            }
        if isinstance(x, eqx.Module):
            cls = type(x)
            if cls.__module__.split(".")[0] not in _PACKAGES:
                raise TypeError(
                    f"{where} is a {cls.__module__}.{cls.__qualname__}, which is "
                    f"not one of vehpc's or diffrax's classes: a file may name "
                    f"only those (loading never runs code of your own)"
                )
            fields = {
                f.name: self.encode(getattr(x, f.name), f"{where}.{f.name}")
                for f in dataclasses.fields(x)
            }
            return {"module": f"{cls.__module__}:{cls.__qualname__}", "fields": fields}
        raise TypeError(
            f"{where} is a {type(x).__name__}, which cannot be saved (functions "
            f"and other objects would need code to be run to load them)"
        )


def save(path: str | os.PathLike, obj) -> pathlib.Path:
    """Write `obj` (a result, a `Problem`, or a tuple, list or dict of them) to
    `path` (`.npz` is added if missing); the path written.

    Raises `TypeError` naming the part of `obj` that cannot be saved: a
    function, a class of your own, or a traced value."""
    from . import __version__

    writer = _Writer()
    tree = writer.encode(obj, type(obj).__name__)
    header = {
        "format": FORMAT,
        "version": VERSION,
        "vehpc": __version__,
        "jax": jax.__version__,
        "numpy": np.__version__,
        "tree": tree,
    }
    path = pathlib.Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    np.savez(path, header=np.asarray(json.dumps(header)), **writer.arrays)
    return path


class _Reader:
    def __init__(self, arrays, path):
        self.arrays, self.path = arrays, path

    def fail(self, why: str):
        raise ValueError(f"{self.path} is not a valid vehpc file: {why}")

    def decode(self, x):
        if x is None or isinstance(x, (bool, int, float, str)):
            return x
        if not isinstance(x, dict) or len(x) == 0:
            self.fail(f"unexpected entry {x!r}")
        if "float" in x:
            return float(x["float"])
        if "array" in x:
            if x["array"] not in self.arrays:
                self.fail(f"array {x['array']!r} is missing")
            value = self.arrays[x["array"]]
            if x.get("kind") == "key":
                return jax.random.wrap_key_data(value, impl=x.get("impl"))
            return jax.device_put(value) if x.get("kind") == "jax" else value
        if "tuple" in x:
            return tuple(self.decode(v) for v in x["tuple"])
        if "list" in x:
            return [self.decode(v) for v in x["list"]]
        if "dict" in x:
            return {k: self.decode(v) for k, v in x["dict"].items()}
        if "items" in x:
            pairs = x["items"]
            if not isinstance(pairs, list) or not all(
                isinstance(p, list) and len(p) == 2 for p in pairs
            ):
                self.fail(f"unexpected dict items {pairs!r}")
            out = {}
            for k, v in pairs:
                key = self.decode(k)
                plain = (str, int, float, bool, type(None))
                if not isinstance(key, plain) and not (
                    isinstance(key, tuple) and all(isinstance(e, plain) for e in key)
                ):
                    self.fail(f"unexpected dict key {key!r}")
                out[key] = self.decode(v)
            return out
        if "module" in x:
            return self.module(x["module"], x.get("fields", {}))
        self.fail(f"unexpected entry {x!r}")

    def module(self, name: str, fields: dict):
        module, _, qualname = str(name).partition(":")
        if module.split(".")[0] not in _PACKAGES:
            self.fail(f"it names {name!r}, outside vehpc and diffrax")
        try:
            cls = importlib.import_module(module)
            for part in qualname.split("."):
                cls = getattr(cls, part)
        except (ImportError, AttributeError):
            self.fail(f"it names {name!r}, which this vehpc does not have")
        if not (isinstance(cls, type) and issubclass(cls, eqx.Module)):
            self.fail(f"{name!r} is not a module class")
        every = {f.name: f for f in dataclasses.fields(cls)}
        # A field added since the file was written takes its default.
        defaults = {
            name: f.default
            for name, f in every.items()
            if name not in fields and f.default is not dataclasses.MISSING
        }
        if set(fields) | set(defaults) != set(every):
            self.fail(
                f"{name!r} has fields {sorted(every)} in this vehpc, the file "
                f"{sorted(fields)}"
            )
        obj = object.__new__(cls)
        for key, value in fields.items():
            object.__setattr__(obj, key, self.decode(value))
        for key, value in defaults.items():
            object.__setattr__(obj, key, value)
        return obj


def load(path: str | os.PathLike):
    """The object `save` wrote to `path`, rebuilt without running code of the
    file's (no pickle).

    Raises `ValueError` for a file that is not one of vehpc's, is truncated or
    corrupted, or comes from a newer format version."""
    path = pathlib.Path(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except FileNotFoundError:
        raise
    except Exception as err:
        # Whatever a damaged archive makes zipfile or numpy's array-header
        # parser raise (BadZipFile, a CRC error, SyntaxError, MemoryError for
        # an absurd shape...): reading runs no code of the file's.
        raise ValueError(
            f"{path} is not a readable vehpc file (truncated or corrupted?): {err}"
        ) from None
    reader = _Reader(arrays, path)
    try:
        header = json.loads(str(arrays.pop("header")))
    except (KeyError, json.JSONDecodeError):
        reader.fail("it has no header")
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        reader.fail("its header does not name the vehpc-result format")
    version = header.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise ValueError(
            f"{path} is in vehpc-result format version {version!r}, newer than "
            f"this vehpc reads ({VERSION}; written by vehpc "
            f"{header.get('vehpc')}): upgrade vehpc to load it"
        )
    return reader.decode(header.get("tree"))


class AbstractResult(eqx.Module):
    """What every result of vehpc's methods can do beyond its statistics: be
    saved (`save`, read back by `vehpc.load`) and labelled (`to_xarray`,
    `to_dataframe`, with the `labelled` extra)."""

    def save(self, path) -> pathlib.Path:
        """Write this result to `path`, a `.npz` file that `vehpc.load` reads
        back (`vehpc.save`)."""
        return save(path, self)

    def to_xarray(self):
        """The statistics as an `xarray.Dataset`: dims `time` and `state` (the
        model's `state_names`), a gPC result's coefficients along `term`."""
        from ._labelled import to_xarray

        return to_xarray(self)

    def to_dataframe(self):
        """The statistics as a tidy `pandas.DataFrame`: one row per time and
        state, columns `time`, `state`, `mean`, `var`, `std`."""
        from ._labelled import to_dataframe

        return to_dataframe(self)
