"""The checker's report: every :class:`Problem` of one or more files, and the
:class:`DataError` that lists the errors."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import UserError


class DataError(UserError):
    """A recording with errors (the message lists every error, one per line).

    ``report`` is the full :class:`Report` (warnings included) when there is one.
    """

    def __init__(self, message: str, report: "Report | None" = None):
        super().__init__(message)
        self.report = report



@dataclass(frozen=True)
class Problem:
    """One problem: severity ("error" or "warning"), where it is, and what is wrong."""

    severity: str
    file: str
    animal: str | None
    trial: str | None
    field: str | None
    message: str

    def where(self) -> str:
        parts = [self.file]
        if self.animal is not None:
            parts.append(f"animal {self.animal}")
        if self.trial is not None:
            parts.append(f"trial {self.trial!r}")
        if self.field is not None:
            parts.append(f"field {self.field!r}")
        return ": ".join(parts)

    def __str__(self) -> str:
        return f"{self.severity}: {self.where()}: {self.message}"


@dataclass
class Report:
    """Every problem found in one or more files; ``ok`` when there is no error."""

    problems: list[Problem] = field(default_factory=list)
    files: list[str] = field(default_factory=list)

    def add(self, severity: str, file, animal, trial, fld, message: str) -> None:
        self.problems.append(Problem(severity, str(file), None if animal is None else str(animal),
                                     trial, fld, message))

    def error(self, file, animal, trial, fld, message: str) -> None:
        self.add("error", file, animal, trial, fld, message)

    def warning(self, file, animal, trial, fld, message: str) -> None:
        self.add("warning", file, animal, trial, fld, message)

    def extend(self, other: "Report") -> None:
        self.problems.extend(other.problems)
        self.files.extend(f for f in other.files if f not in self.files)

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors

    def find(self, trial: str | None = None, fld: str | None = None,
             severity: str | None = None) -> list[Problem]:
        """Problems matching the given trial, field and severity (None: any)."""
        return [p for p in self.problems
                if (trial is None or p.trial == trial) and (fld is None or p.field == fld)
                and (severity is None or p.severity == severity)]

    def summary(self) -> str:
        files = ", ".join(self.files) or "(no file)"
        return f"{files}: {len(self.errors)} error(s), {len(self.warnings)} warning(s)"

    def __str__(self) -> str:
        return "\n".join([str(p) for p in self.errors] + [str(p) for p in self.warnings]
                         + [self.summary()])

    def raise_for_errors(self) -> None:
        """Raise :class:`DataError` listing every error (one line each) if there is one."""
        if self.errors:
            lines = [str(p) for p in self.errors]
            raise DataError("\n".join(lines) if len(lines) == 1 else
                            f"{len(lines)} errors:\n" + "\n".join(lines), report=self)

