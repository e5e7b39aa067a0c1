"""Demo seed & key of the simulated ECU (documented, deliberately not secret).

Real ECUs compute the key from the seed with an OEM algorithm shipped as a DLL/SO
(``XCP_ComputeKeyFromSeed``). The simulator uses this published toy algorithm so a
dry run exercises the same GET_SEED / UNLOCK sequence without any secret:

    key[i] = ((seed[i] XOR 0xA5) + 0x3C * resource + 7 * i) mod 256,  i = 0 .. len(seed) - 1

rotated left by one byte (``key = key[1:] + key[:1]``). ``resource`` is the XCP
resource bit being unlocked (1 = CAL/PAG, 4 = DAQ), so a key for one resource does
not unlock another.

:func:`compute_key` has the signature pyxcp expects of
``General.seed_n_key_function`` and benchctl of ``ecu.seed_key``
(``"sim.seedkey:compute_key"``).
"""

from __future__ import annotations

import random

SEED_LENGTH_BYTES = 4
_XOR_MASK = 0xA5
_RESOURCE_WEIGHT = 0x3C
_POSITION_WEIGHT = 7


def compute_key(resource: int, seed: bytes) -> bytes:
    """Compute the demo key for a seed.

    Parameters
    ----------
    resource : int
        XCP resource bit being unlocked (``0x01`` CAL/PAG, ``0x04`` DAQ, ...).
    seed : bytes
        Seed returned by GET_SEED.

    Returns
    -------
    bytes
        The key, as long as the seed.
    """
    mixed = bytes(
        ((byte ^ _XOR_MASK) + _RESOURCE_WEIGHT * resource + _POSITION_WEIGHT * index) & 0xFF
        for index, byte in enumerate(bytes(seed))
    )
    return mixed[1:] + mixed[:1]


def make_seed(rng: random.Random, length_bytes: int = SEED_LENGTH_BYTES) -> bytes:
    """Draw a fresh seed.

    Parameters
    ----------
    rng : random.Random
        Source of randomness (seeded by the caller for reproducible runs).
    length_bytes : int
        Seed length; at most 6 keeps seed and key within one classic-CAN frame.

    Returns
    -------
    bytes
        The seed.
    """
    return bytes(rng.randrange(256) for _ in range(length_bytes))
