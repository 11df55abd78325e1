"""Vehicle profiles shipped with the package: TOML files of the ``--config`` schema.

``offboard fly|demo|simulate|replay --profile NAME`` loads ``offboard/profiles/NAME.toml``;
``--profile PATH.toml`` loads any file. See docs/flying.md ("Vehicle profiles").
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

PROFILE_SUFFIX = ".toml"


def shipped_profiles() -> list[str]:
    """Names of the profiles shipped in this package, sorted."""
    root = resources.files(__name__)
    return sorted(
        p.name[: -len(PROFILE_SUFFIX)] for p in root.iterdir() if p.name.endswith(PROFILE_SUFFIX)
    )


def profile_path(name_or_path: str) -> Path | None:
    """The file of a shipped profile NAME, or NAME itself when it is an existing file; None
    when it is neither."""
    if name_or_path in shipped_profiles():
        return Path(str(resources.files(__name__) / f"{name_or_path}{PROFILE_SUFFIX}"))
    p = Path(name_or_path)
    return p if p.is_file() else None
