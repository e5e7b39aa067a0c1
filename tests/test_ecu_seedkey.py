"""Loading seed & key algorithms: ``module:function`` and shared libraries (ctypes)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from benchctl.ecu.seedkey import SeedKeyError, load_seed_key
from benchctl.errors import InputError
from sim.seedkey import compute_key

# The simulator's demo algorithm, as an ASAM seed & key library would export it.
# Resource 0x10 (PGM) is refused, and a 1-byte key buffer is "too small".
SEED_KEY_C = r"""
#include <stdint.h>
uint32_t XCP_ComputeKeyFromSeed(uint8_t privilege, uint8_t seed_len, const uint8_t *seed,
                                uint8_t *key_len, uint8_t *key) {
    uint8_t mixed[255];
    if (privilege == 0x10) return 1;
    if (*key_len < seed_len) return 3;
    for (int i = 0; i < seed_len; ++i)
        mixed[i] = (uint8_t)((seed[i] ^ 0xA5) + 0x3C * privilege + 7 * i);
    for (int i = 0; i < seed_len; ++i) key[i] = mixed[(i + 1) % seed_len];
    *key_len = seed_len;
    return 0;
}
"""


@pytest.fixture(scope="module")
def seed_key_library(tmp_path_factory):
    compiler = shutil.which("cc") or shutil.which("gcc")
    assert compiler, "a C compiler is needed to build the test seed & key library"
    folder = tmp_path_factory.mktemp("seedkey")
    source = folder / "seedkey.c"
    source.write_text(SEED_KEY_C)
    library = folder / "libseedkey.so"
    subprocess.run([compiler, "-shared", "-fPIC", "-O2", "-o", str(library), str(source)], check=True)
    return library


def bad_key(resource: int, seed: bytes) -> bytes:
    raise RuntimeError("dongle not found")


def empty_key(resource: int, seed: bytes) -> bytes:
    return b""


NOT_CALLABLE = 42


@pytest.mark.parametrize(
    ("resource", "seed"),
    [(0x01, b"\x00\x01\x02\x03"), (0x04, b"\xff\xfe\xfd\xfc"), (0x01, b"\x5a"), (0x04, bytes(range(6)))],
)
def test_python_function_and_library_give_the_simulators_key(seed_key_library, resource, seed):
    expected = compute_key(resource, seed)
    assert load_seed_key("sim.seedkey:compute_key")(resource, seed) == expected
    assert load_seed_key(str(seed_key_library))(resource, seed) == expected


def test_library_refusal_names_the_asam_result(seed_key_library):
    with pytest.raises(SeedKeyError, match="refused resource 0x10: ERR_PRIVILEGE_NOT_AVAILABLE"):
        load_seed_key(str(seed_key_library))(0x10, b"\x01\x02")


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("", "empty seed & key reference"),
        ("sim.seedkey", "expected 'package.module:function'"),
        ("no_such_module_xyz:f", "cannot be imported"),
        ("sim.seedkey:no_such_function", "has no function 'no_such_function'"),
        (f"{__name__}:NOT_CALLABLE", "has no function 'NOT_CALLABLE'"),
        ("/no/such/libseedkey.so", "not found"),
    ],
)
def test_unloadable_specs_are_input_errors(spec, message):
    with pytest.raises(InputError, match=message) as info:
        load_seed_key(spec)
    assert info.value.key == "ecu.seed_key"


def test_a_library_without_the_function_is_an_input_error(tmp_path):
    compiler = shutil.which("cc") or shutil.which("gcc")
    source = tmp_path / "empty.c"
    source.write_text("int unrelated(void) { return 0; }\n")
    library = tmp_path / "libempty.so"
    subprocess.run([compiler, "-shared", "-fPIC", "-o", str(library), str(source)], check=True)
    with pytest.raises(InputError, match="lacks XCP_ComputeKeyFromSeed"):
        load_seed_key(str(library))


@pytest.mark.parametrize(
    ("function", "message"),
    [("bad_key", "failed for resource 0x01: dongle not found"), ("empty_key", "returned no key bytes")],
)
def test_failing_algorithms_raise_seed_key_error(function, message):
    compute = load_seed_key(f"{__name__}:{function}")
    with pytest.raises(SeedKeyError, match=message):
        compute(0x01, b"\x00\x01")
