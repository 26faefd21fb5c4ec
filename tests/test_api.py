"""The package's layers: calibration builds on jaxsph's public API only, jaxsph never
imports calibration, and no module reaches into another's private names; the licence and the
citation file match the package."""
import ast
from pathlib import Path

import pytest

import jaxsph

ROOT = Path(__file__).resolve().parents[1]


def _trees(package):
    paths = sorted((ROOT / package).rglob("*.py"))
    assert len(paths) > 3, f"{package}: no modules found"
    for path in paths:
        yield path.relative_to(ROOT), ast.parse(path.read_text())


def _module_name(path: Path) -> str:
    """jaxsph/physics/walls.py -> jaxsph.physics.walls (a package's __init__.py: the package)."""
    parts = list(path.with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported_modules(path: Path, tree) -> set:
    """The package's own modules ``path`` imports (relative imports resolved; ``from . import a``
    names the module a where it is one, else the package)."""
    own = {_module_name(p.relative_to(ROOT)) for p in (ROOT / path.parts[0]).rglob("*.py")}
    here = _module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = ".".join(package[:len(package) - node.level + 1])
            module = f"{base}.{node.module}" if node.module else base
            for a in node.names:
                found.add(f"{module}.{a.name}" if f"{module}.{a.name}" in own else module)
    return found & own


def test_every_public_name_resolves():
    for name in jaxsph.__all__:
        assert getattr(jaxsph, name) is not None, name


def test_calibration_uses_only_the_public_api():
    public = set(jaxsph.__all__)
    bad = []
    for path, tree in _trees("calibration"):
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxsph"):
                if node.module != "jaxsph":
                    bad.append(f"{path}:{node.lineno}: from {node.module} import ...")
                bad += [f"{path}:{node.lineno}: {a.name}" for a in node.names if a.name not in public]
            elif isinstance(node, ast.Import):
                bad += [f"{path}:{node.lineno}: import {a.name}" for a in node.names
                        if a.name.startswith("jaxsph.")]
            elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                  and node.value.id == "jaxsph" and node.attr not in public):
                bad.append(f"{path}:{node.lineno}: jaxsph.{node.attr}")
    assert not bad, "calibration reaches past jaxsph.__all__:\n" + "\n".join(bad)


def test_jaxsph_never_imports_calibration():
    bad = []
    for path, tree in _trees("jaxsph"):
        if path.name == "cli.py":  # the command line dispatches to both
            continue
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"{path}:{node.lineno}: {n}" for n in names if n.split(".")[0] == "calibration"]
    assert not bad, "\n".join(bad)


# the standard library's public functions whose names begin with an underscore
DOCUMENTED_UNDERSCORED = {"os._exit"}


def test_no_module_uses_another_modules_private_names():
    """``module._name`` across modules (a module's own privates and Python's dunders are its business)."""
    bad = []
    for package in ("jaxsph", "calibration"):
        for path, tree in _trees(package):
            modules = set()
            for node in ast.walk(tree):  # names bound to imported modules
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    modules |= {a.asname or a.name.split(".")[0] for a in node.names}
            for node in ast.walk(tree):
                if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                        and node.value.id in modules and node.attr.startswith("_")
                        and not node.attr.startswith("__")
                        and f"{node.value.id}.{node.attr}" not in DOCUMENTED_UNDERSCORED):
                    bad.append(f"{path}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not bad, "\n".join(bad)


def test_no_import_circles():
    """Module-level or inside a function, an import circle is a layer that knows its user."""
    deps = {_module_name(path): _imported_modules(path, tree) for path, tree in _trees("jaxsph")}
    assert sum(map(len, deps.values())) > 100, "the package's own imports were not found"

    def reach(start):
        seen, todo = set(), [start]
        while todo:
            for nxt in deps.get(todo.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    circles = sorted({tuple(sorted((a, b))) for a in deps for b in deps[a] if a != b and a in reach(b)})
    assert not circles, circles


def test_licence_and_citation_match_the_package():
    """LICENSE is the licence pyproject declares; CITATION.cff cites this version and the paper's DOI
    that results record."""
    import tomllib

    root = ROOT
    declared = tomllib.loads((root / "pyproject.toml").read_text())["project"]["license"]["text"]
    assert (root / "LICENSE").read_text().splitlines()[0] == f"{declared} License"
    cff = (root / "CITATION.cff").read_text()
    assert f'version: "{jaxsph.__version__}"' in cff and f"license: {declared}" in cff
    assert f'doi: "{jaxsph.provenance()["paper_doi"]}"' in cff


def test_the_readme_lists_every_built_in_case():
    """README's case table names each built-in case (a range `a` … `b` counts its ends' family) and
    nothing that is not one."""
    import re

    text = (ROOT / "README.md").read_text()
    table = text.split("## Built-in cases", 1)[1].split("\n## ", 1)[0]
    listed = set()
    for row in (ln for ln in table.splitlines() if ln.startswith("| `")):
        first = row.split("|")[1]
        names = re.findall(r"`([^`]+)`", first)
        if "…" in first and len(names) == 2:  # rajar-case1 … rajar-case4
            stem = names[0].rstrip("0123456789")
            names = [f"{stem}{k}" for k in range(int(names[0][len(stem):]), int(names[1][len(stem):]) + 1)]
        listed |= set(names)
    assert listed == set(jaxsph.builtin_cases())


def test_the_results_record_names_its_provenance_and_what_the_docs_cite():
    """benchmarks/RESULTS.md: every measurement section says which commit recorded it; no machine-local
    temporary path or development session stands in it; every section the docs or the code cite by
    name (`RESULTS.md, "Name"`) is one of its headings."""
    import re

    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    sections = re.split(r"\n(?=## )", text)[1:]
    for sec in sections[1:]:  # the first is "At a glance"
        head = sec.splitlines()[0]
        assert "*Recorded in " in sec.split("\n### ")[0], head
    assert "/tmp/" not in text and not re.search(r"\bsessions?\b", text)
    headings = [ln.lstrip("#").strip() for ln in text.splitlines() if ln.startswith("#")]
    cited = set()
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "jaxsph").rglob("*.py")),
                 *sorted((ROOT / "calibration").glob("*.py"))]:
        cited |= set(re.findall(r'RESULTS\.md, "([^"]+)"', path.read_text()))
    assert cited, "the docs cite sections by name"
    for name in cited:
        assert any(h.startswith(name) or name in h for h in headings), name


def test_the_coefficients_are_defined_once():
    """Params, the case schema, the range checks, params_from_case, the run command's options
    and calibration's fitted names all read jaxsph.coefficients."""
    import dataclasses

    from calibration import parameters
    from jaxsph import cases, cli, coefficients

    table = coefficients.COEFFICIENTS
    assert [f.name for f in dataclasses.fields(jaxsph.Params)] == list(table)
    assert jaxsph.Params() == jaxsph.Params(**{k: c.default for k, c in table.items()})
    assert jaxsph.PARAM_RANGES == {k: (c.lower, c.upper) for k, c in table.items()}
    for name, c in table.items():
        check, default, units, meaning = cases.SCHEMA["physics"][name]
        assert (default, units, meaning) == (c.default, c.units, c.meaning)
        assert check(name, c.lower) == c.lower and check(name, c.upper) == c.upper
        with pytest.raises(cases.CaseError):
            check(name, c.upper + 1.0)
    case = jaxsph.load_case("ritter")
    assert jaxsph.params_from_case(case).as_dict() == {k: float(case.physics[k]) for k in table}
    assert parameters.CALIBRATABLE == coefficients.CALIBRATABLE == ("avis", "bvis", "h_over_d")
    run = next(a for a in cli._parser()._actions if a.dest == "command").choices["run"]
    assert set(coefficients.CALIBRATABLE) <= {a.dest for a in run._actions}


def test_the_layers_are_folders_and_a_module_answers_by_its_own_name():
    """README's layers are jaxsph's folders, every module in one of them; ``jaxsph.walls`` (attribute,
    ``import`` and ``from ... import``) is the very module ``jaxsph.physics.walls``."""
    import importlib

    on_disk = {p.parent.name: set() for p in (ROOT / "jaxsph").glob("*/__init__.py")}
    for p in (ROOT / "jaxsph").glob("*/*.py"):
        if p.name != "__init__.py":
            on_disk[p.parent.name].add(p.stem)
    assert on_disk == {layer: set(modules) for layer, modules in jaxsph.LAYERS.items()}
    assert sorted(p.name for p in (ROOT / "jaxsph").glob("*.py")) == ["__init__.py", "_version.py"]
    readme = (ROOT / "README.md").read_text()
    for layer in jaxsph.LAYERS:
        assert f"`jaxsph/{layer}/`" in readme, layer
    for name, where in jaxsph.SHORTCUTS.items():
        module = importlib.import_module(f"jaxsph.{where}")
        assert getattr(jaxsph, name) is module
        assert importlib.import_module(f"jaxsph.{name}") is module
        assert module.__spec__.name == f"jaxsph.{where}"  # the shortcut does not rename it
    from jaxsph.walls import Walls
    from jaxsph.physics.walls import Walls as walls_from_its_layer
    assert Walls is walls_from_its_layer
    assert jaxsph.io.write_netcdf is jaxsph.write_netcdf is jaxsph.io.files.write_netcdf
    with pytest.raises(AttributeError):
        jaxsph.io._no_such_name
