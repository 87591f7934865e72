"""The scenario as `fleet run` loaded and checked it, handed to every robot it starts.

Issue 14: each robot of a run parsed the scenario's YAML again and validated all of it
(the model, the registry, Theorem 1): for a 100-robot column 32 ms of CPU, and the yaml
module and the model in every one of 100 processes, on top of the launcher's own identical
load. The launcher encodes its `ScenarioConfig` once (msgpack of the runtime dataclasses:
floats exact, inf and NaN included), and msgspec decodes it straight back into them,
checking every field's type: 2.7 ms, no YAML, no model, no second validation.

The bytes travel in one sealed memfd that each robot inherits (`fleet robot --resolved-fd
N`), so nothing is written to the run folder and nothing is left behind. Where there is
no memfd (not Linux), robots read the YAML as before; a robot started by hand always does.
"""

from __future__ import annotations

import dataclasses
import os

import msgspec

from fleet.scenario.errors import ConfigError
from fleet.scenario.runtime import ScenarioConfig

_SEALS = ("F_SEAL_SEAL", "F_SEAL_SHRINK", "F_SEAL_GROW", "F_SEAL_WRITE")  # read-only for all


def encode(config: ScenarioConfig) -> bytes:
    # Theorem 1's verdicts stay with the launcher, which logged them: a robot needs none.
    return msgspec.msgpack.encode(dataclasses.replace(config, feasibility=()))


def decode(data: bytes, source: str = "<handoff>") -> ScenarioConfig:
    try:
        return msgspec.msgpack.decode(data, type=ScenarioConfig)
    except msgspec.DecodeError as exc:  # (ValidationError is one)
        raise ConfigError(source, "--resolved-fd", f"not a scenario handed over by fleet run "
                                                   f"({exc})") from None


def handoff_fd(config: ScenarioConfig) -> int | None:
    """A sealed memfd holding `config`, for the caller to close at the end of the run (not
    inherited but by a child given it in `pass_fds`); None where the OS has no memfd."""
    if not hasattr(os, "memfd_create"):
        return None
    import fcntl

    fd = os.memfd_create("fleet-scenario", os.MFD_CLOEXEC | os.MFD_ALLOW_SEALING)
    data = encode(config)
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    seals = 0
    for name in _SEALS:
        seals |= getattr(fcntl, name, 0)
    if hasattr(fcntl, "F_ADD_SEALS"):
        fcntl.fcntl(fd, fcntl.F_ADD_SEALS, seals)
    return fd


def read_fd(fd: int, source: str) -> ScenarioConfig:
    """The scenario in the memfd `fd` that `handoff_fd` made (closed after reading)."""
    try:
        data = os.pread(fd, os.fstat(fd).st_size, 0)
    except OSError as exc:
        raise ConfigError(source, "--resolved-fd", f"cannot read fd {fd}: {exc.strerror}"
                          ) from None
    finally:
        try:
            os.close(fd)
        except OSError:
            pass
    return decode(data, source)
