"""Seed & key: load the plan's ``seed_key`` into pyxcp's ``seed_n_key_function`` form.

A plan names the algorithm, never a secret:

* ``"package.module:function"`` -- a Python function ``key = f(resource: int, seed: bytes)``;
* a path to a shared library (``.so``/``.dll``/``.dylib``) exporting the ASAM function
  ``DWORD XCP_ComputeKeyFromSeed(BYTE privilege, BYTE seed_len, BYTE *seed,
  BYTE *key_len, BYTE *key)`` (return 0 = ok; ``key_len`` is the buffer size on entry
  and the key length on return). It is loaded in-process with :mod:`ctypes`, so it must
  match the interpreter's bit width.

Both become the same :data:`SeedKeyFunction`.
"""

from __future__ import annotations

import ctypes
import importlib
from collections.abc import Callable
from pathlib import Path

from benchctl.errors import EcuError, InputError

SeedKeyFunction = Callable[[int, bytes], bytes]

#: Key buffer offered to a seed & key library.
KEY_BUFFER_BYTES = 255

#: File name endings treated as shared libraries.
LIBRARY_SUFFIXES = (".so", ".dll", ".dylib")

#: ASAM XCP_ComputeKeyFromSeed return codes.
LIBRARY_RESULTS = {
    0: "ACK",
    1: "ERR_PRIVILEGE_NOT_AVAILABLE",
    2: "ERR_INVALID_SEED_LENGTH",
    3: "ERR_UNSUFFICIENT_KEY_LENGTH",
}

_CONFIG_KEY = "ecu.seed_key"


class SeedKeyError(EcuError):
    """Computing a key failed (the algorithm raised, refused, or returned no bytes)."""


def _looks_like_library(spec: str) -> bool:
    if spec.lower().endswith(LIBRARY_SUFFIXES):
        return True
    return ("/" in spec or "\\" in spec) and Path(spec).is_file()


def load_seed_key(spec: str) -> SeedKeyFunction:
    """Load a seed & key algorithm.

    Parameters
    ----------
    spec : str
        ``"package.module:function"`` or a path to a shared library.

    Returns
    -------
    SeedKeyFunction
        ``key = f(resource, seed)``; raises :class:`SeedKeyError` when the algorithm
        fails, with the resource named.

    Raises
    ------
    InputError
        The module, function or library cannot be loaded (``key`` = ``ecu.seed_key``).
    """
    text = spec.strip()
    if not text:
        raise InputError("empty seed & key reference", key=_CONFIG_KEY)
    if _looks_like_library(text):
        return _load_library(Path(text))
    return _checked(_load_python(text), text)


def _load_python(spec: str) -> SeedKeyFunction:
    module_name, sep, function_name = spec.partition(":")
    if not sep or not module_name or not function_name:
        raise InputError(
            f"seed & key {spec!r}: expected 'package.module:function' or a shared library path",
            key=_CONFIG_KEY,
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise InputError(f"seed & key module {module_name!r} cannot be imported: {exc}", key=_CONFIG_KEY) from exc
    function = getattr(module, function_name, None)
    if not callable(function):
        raise InputError(f"seed & key: {module_name!r} has no function {function_name!r}", key=_CONFIG_KEY)
    return function


def _checked(function: SeedKeyFunction, origin: str) -> SeedKeyFunction:
    """Wrap ``function`` so that failures become :class:`SeedKeyError` and keys bytes."""

    def compute_key(resource: int, seed: bytes) -> bytes:
        try:
            key = function(resource, bytes(seed))
        except SeedKeyError:
            raise
        except Exception as exc:  # a user's algorithm may raise anything
            raise SeedKeyError(f"seed & key {origin} failed for resource 0x{resource:02X}: {exc}") from exc
        if not isinstance(key, (bytes, bytearray, memoryview, list, tuple)) or len(key) == 0:
            raise SeedKeyError(f"seed & key {origin} returned no key bytes for resource 0x{resource:02X}: {key!r}")
        try:
            return bytes(key)
        except (TypeError, ValueError) as exc:
            raise SeedKeyError(f"seed & key {origin} returned {key!r}, not bytes") from exc

    compute_key.__name__ = f"seed_key[{origin}]"
    return compute_key


def _load_library(path: Path) -> SeedKeyFunction:
    if not path.is_file():
        raise InputError(f"seed & key library {str(path)!r} not found", key=_CONFIG_KEY)
    try:
        library = ctypes.CDLL(str(path.resolve()))
        native = library.XCP_ComputeKeyFromSeed
    except (OSError, AttributeError) as exc:
        raise InputError(
            f"seed & key library {str(path)!r} cannot be loaded or lacks XCP_ComputeKeyFromSeed: {exc}",
            key=_CONFIG_KEY,
        ) from exc
    native.restype = ctypes.c_uint32
    native.argtypes = [
        ctypes.c_uint8,
        ctypes.c_uint8,
        ctypes.POINTER(ctypes.c_uint8),
        ctypes.POINTER(ctypes.c_uint8),
        ctypes.POINTER(ctypes.c_uint8),
    ]

    def compute_key(resource: int, seed: bytes) -> bytes:
        if len(seed) > 255:
            raise SeedKeyError(f"seed of {len(seed)} bytes is too long for XCP_ComputeKeyFromSeed")
        seed_buffer = (ctypes.c_uint8 * max(1, len(seed)))(*seed)
        key_buffer = (ctypes.c_uint8 * KEY_BUFFER_BYTES)()
        key_length = ctypes.c_uint8(KEY_BUFFER_BYTES)
        result = native(resource, len(seed), seed_buffer, ctypes.byref(key_length), key_buffer)
        return _library_key(result, bytes(key_buffer[: key_length.value]), resource)

    def _library_key(result: int, key: bytes, resource: int) -> bytes:
        if result != 0:
            name = LIBRARY_RESULTS.get(result, f"error {result}")
            raise SeedKeyError(f"seed & key library {path.name} refused resource 0x{resource:02X}: {name}")
        return key

    return _checked(compute_key, path.name)
