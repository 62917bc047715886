"""The one error tree of gcs-formation.

::

    FormationError                      base of everything we raise on purpose
    ├── MissionConfigError              a mission file is wrong (file, key path, expectation)
    ├── SimulationError                 an offline run could not proceed (e.g. non-finite state)
    ├── LinkError                       a transport failed
    │   └── LinkTimeout                 nothing arrived before a deadline
    └── VehicleCommandError             a vehicle refused or did not acknowledge a command

Commands return or raise; nothing prints an error and returns ``None``.
"""

from __future__ import annotations


class FormationError(Exception):
    """Base class of all gcs-formation errors."""


class MissionConfigError(FormationError):
    """A mission file is invalid.

    ``str(err)`` is one line: ``FILE: KEY.PATH: what was expected``.
    """

    def __init__(self, file: str, key_path: str, expected: str) -> None:
        self.file = file
        self.key_path = key_path
        self.expected = expected
        where = f"{file}: {key_path}" if key_path else file
        super().__init__(f"{where}: {expected}")


class SimulationError(FormationError):
    """An offline simulation could not continue."""


class LinkError(FormationError):
    """A MAVLink transport failed."""


class LinkTimeout(LinkError):
    """Nothing arrived on a link before its deadline."""


class VehicleCommandError(FormationError):
    """A vehicle refused a command or never acknowledged it.

    ``result`` is the MAV_RESULT (or None on timeout); ``status_text`` quotes the
    vehicle's own STATUSTEXT explanation when it sent one.
    """

    def __init__(
        self,
        message: str,
        *,
        command: int | None = None,
        result: int | None = None,
        status_text: str | None = None,
    ) -> None:
        self.command = command
        self.result = result
        self.status_text = status_text
        super().__init__(message + (f" (vehicle said: {status_text!r})" if status_text else ""))
