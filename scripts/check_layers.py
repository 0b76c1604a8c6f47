"""The import contracts of docs/design-notes.md (Layers), checked on the source: every import
statement, at any depth (imports inside functions count too).

- ``interfaces`` (the wire contract) imports no other package of the project;
- ``physics`` (shared physics) and ``runtime`` (shared runtime) import only ``interfaces``, so
  none of the three bottom packages imports a service, ``recordings`` or ``hil``;
- ``dp_service``, ``plant_service`` and ``bridge`` never import one another;
- ``recordings`` never imports ``hil``.

Usage: ``python scripts/check_layers.py`` (``make lint`` runs it); exit 1 listing each broken
contract with file and line.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT = (
    "interfaces",
    "runtime",
    "physics",
    "dp_service",
    "plant_service",
    "ardusub_sim",
    "bridge",
    "recordings",
    "hil",
)
SERVICES = ("dp_service", "plant_service", "bridge")


def _all_but(*allowed: str) -> tuple[str, ...]:
    return tuple(p for p in PROJECT if p not in allowed)


# (importing package, packages it must not import, the contract's name)
CONTRACTS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("interfaces", _all_but("interfaces"), "the contract package imports nothing of the project"),
    ("physics", _all_but("physics", "interfaces"), "physics imports only interfaces"),
    ("runtime", _all_but("runtime", "interfaces"), "runtime imports only interfaces"),
    *(
        (
            s,
            tuple(o for o in SERVICES if o != s),
            "dp_service, plant_service and bridge never import each other",
        )
        for s in SERVICES
    ),
    ("recordings", ("hil",), "recordings never imports hil"),
)


def imported(path: Path) -> Iterator[tuple[int, str]]:
    """(line, top-level package) of every absolute import in one file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name.split(".", 1)[0]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module.split(".", 1)[0]


def violations(root: Path = ROOT) -> list[str]:
    """Each broken contract as 'file:line: package imports other (contract)'."""
    out = []
    for package, forbidden, contract in CONTRACTS:
        for path in sorted((root / package).rglob("*.py")):
            for line, top in imported(path):
                if top in forbidden:
                    rel = path.relative_to(root)
                    out.append(f"{rel}:{line}: {package} imports {top} ({contract})")
    return out


def main() -> int:
    found = violations()
    for v in found:
        print(v, file=sys.stderr)
    if found:
        print(f"check_layers: {len(found)} import(s) break the layers", file=sys.stderr)
        return 1
    print(f"check_layers: {len(CONTRACTS)} contracts hold")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
