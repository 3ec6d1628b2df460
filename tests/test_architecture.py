"""The shape every HTTP domain shares (CONTRIBUTING.md), checked so it cannot drift: the same
files in each domain, and routes that never touch the database themselves."""

from __future__ import annotations

import ast
from pathlib import Path

SERVICE = Path(__file__).resolve().parent.parent / "service"
DOMAIN_FILES = {"routes.py", "schemas.py", "service.py", "repository.py"}
# Routes parse, call the domain's service and shape the answer: no SQL, no transactions.
FORBIDDEN = ("sqlalchemy", "service.db.engine")


def _domains() -> list[Path]:
    return sorted(p.parent for p in SERVICE.glob("*/routes.py"))


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_every_http_domain_has_routes_schemas_service_and_repository() -> None:
    domains = _domains()
    assert len(domains) >= 7, domains
    for d in domains:
        missing = DOMAIN_FILES - {p.name for p in d.glob("*.py")}
        assert not missing, f"service/{d.name} lacks {sorted(missing)}"


def test_no_routes_module_queries_the_database() -> None:
    offenders = []
    # service/api holds routes too (system, docs) beside the infrastructure (deps.py owns
    # authentication's read transaction).
    api_routes = [p for p in sorted((SERVICE / "api").glob("*.py")) if p.name != "deps.py"]
    for path in [d / "routes.py" for d in _domains()] + api_routes:
        bad = sorted(m for m in _imports(path) if m.startswith(FORBIDDEN))
        if bad:
            offenders.append(f"{path.relative_to(SERVICE.parent)} imports {', '.join(bad)}")
    assert offenders == []
