"""The package's layering, checked statically from every module's imports (``ast``, no imports run).

Layers (``docs/architecture.md``, "Layering"), lowest first:

* core: ``kernels``, ``gpis.*``, ``surface``, ``numerics``, ``priors``, ``io`` and ``limits`` import
  only each other;
* ``acquisition`` and ``strategies.*`` import only the core and each other;
* ``control.*`` imports only ``numerics`` and itself;
* ``shapes.*`` imports only ``numerics``, ``io`` (atomic writes of its caches) and itself;
* ``metrics`` imports the core and ``shapes``;
* ``sim.*`` imports the core, ``acquisition``, ``strategies``, ``control``, ``shapes``, ``metrics``
  and ``sim``;
* nothing imports ``jaxgpis.cli``; none of the layers above imports the root ``jaxgpis`` package
  (its ``__init__`` re-exports everything);
* no module imports a private name (``from m import _x``, ``m._x`` on an imported jaxgpis module)
  of another module, nor a private module (``jaxgpis.control._utils``) except from its own package
  directory. This one also holds for ``tests/``, ``benchmarks/`` and ``examples/``.

Imports inside functions and ``TYPE_CHECKING`` blocks count the same as top-level ones.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKG = "jaxgpis"

CORE = (
    "jaxgpis.kernels",
    "jaxgpis.gpis",
    "jaxgpis.surface",
    "jaxgpis.numerics",
    "jaxgpis.priors",
    "jaxgpis.io",
    "jaxgpis.limits",
)
DECIDE = ("jaxgpis.acquisition", "jaxgpis.strategies")
CONTROL = ("jaxgpis.control",)
SHAPES = ("jaxgpis.shapes",)
METRICS = ("jaxgpis.metrics",)
SIM = ("jaxgpis.sim",)

# (name of the rule, modules it constrains, modules they may import)
LAYERS = (
    ("core imports only core", CORE, CORE),
    ("acquisition/strategies import only core + themselves", DECIDE, CORE + DECIDE),
    ("control imports only numerics + control", CONTROL, ("jaxgpis.numerics",) + CONTROL),
    (
        "shapes imports only numerics, io + shapes",
        SHAPES,
        ("jaxgpis.numerics", "jaxgpis.io") + SHAPES,
    ),
    ("metrics imports only core + shapes", METRICS, CORE + SHAPES + METRICS),
    (
        "sim imports only core, acquisition, strategies, control, shapes, metrics, sim",
        SIM,
        CORE + DECIDE + CONTROL + SHAPES + METRICS + SIM,
    ),
)

# Legacy import paths kept for old callers: they re-export private-module names by design.
EXEMPT_PRIVATE = {
    # the round-1 module path jaxgpis.sim._rollout_core: a shim over jaxgpis.sim.physics
    "jaxgpis/sim/_rollout_core.py",
}

# Known violations that need a design change, not an import rename (reported, not fixed here).
# Each entry must still occur (test_known_violations_still_exist), so a fixed one is removed.
KNOWN: set[tuple[str, str]] = set()


@dataclass(frozen=True)
class Violation:
    path: str
    line: int
    what: str
    rule: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.what}  [{self.rule}]"


def _within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _private(part: str) -> bool:
    return part.startswith("_") and not (part.startswith("__") and part.endswith("__"))


def module_name(rel: str) -> str:
    """``"jaxgpis/sim/ideal.py"`` -> ``"jaxgpis.sim.ideal"``; ``pkg/__init__.py`` -> ``"pkg"``."""
    parts = list(Path(rel).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _package_dir(rel: str) -> str:
    return Path(rel).parent.as_posix()


def imports_of(source: str, rel: str, modules: set[str]) -> list[tuple[int, str, str]]:
    """The jaxgpis imports of one file as ``(line, target module, how)``.

    ``target`` is the module the statement depends on: for ``from a.b import c`` it is ``a.b.c``
    when that is a module, else ``a.b``. Attribute chains on imported jaxgpis modules
    (``kinematic._greedy_segment``) are reported as ``(line, "<module>.<attr>", "attribute")``.
    """
    tree = ast.parse(source, filename=rel)
    here = module_name(rel) if rel.startswith(PKG + "/") else None
    is_pkg = rel.endswith("__init__.py")
    out: list[tuple[int, str, str]] = []
    bound: dict[str, str] = {}  # local name -> jaxgpis module it refers to
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == PKG or a.name.startswith(PKG + "."):
                    out.append((node.lineno, a.name, f"import {a.name}"))
                    if a.asname:
                        bound[a.asname] = a.name
                    else:
                        bound[a.name.split(".")[0]] = PKG
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                if here is None:
                    continue
                parts = here.split(".")
                keep = len(parts) - node.level + (1 if is_pkg else 0)
                base = ".".join(parts[:keep] + ([base] if base else []))
            if not (base == PKG or base.startswith(PKG + ".")):
                continue
            for a in node.names:
                full = f"{base}.{a.name}"
                how = f"from {base} import {a.name}"
                if full in modules:
                    out.append((node.lineno, full, how))
                    bound[a.asname or a.name] = full
                else:  # a name of module ``base`` (kept in the target when private)
                    out.append((node.lineno, full if _private(a.name) else base, how))
    # attribute access on names bound to jaxgpis modules: jaxgpis.sim._x, kinematic._y
    inner = {
        id(n.value)
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Attribute)
    }
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or id(node) in inner:
            continue  # only the outermost Attribute of a chain, so each access counts once
        chain = []
        cur: ast.expr = node
        while isinstance(cur, ast.Attribute):
            chain.append(cur.attr)
            cur = cur.value
        if not isinstance(cur, ast.Name) or cur.id not in bound:
            continue
        chain.reverse()
        mod = bound[cur.id]
        for part in chain:
            if _private(part):
                out.append((node.lineno, f"{mod}.{part}", f"{cur.id}.{'.'.join(chain)}"))
                break
            if f"{mod}.{part}" not in modules:
                break
            mod = f"{mod}.{part}"
    return out


def check_file(source: str, rel: str, modules: set[str]) -> list[Violation]:
    """Every layering violation in one file (``rel``: its path relative to the repository)."""
    here = module_name(rel) if rel.startswith(PKG + "/") else None
    found: list[Violation] = []
    for line, target, how in imports_of(source, rel, modules):
        v = lambda rule, line=line, how=how: found.append(Violation(rel, line, how, rule))  # noqa: E731
        # private names and private modules
        parts = target.split(".")
        priv = [i for i, p in enumerate(parts) if _private(p)]
        if priv and rel not in EXEMPT_PRIVATE:
            i = priv[0]
            owner = ".".join(parts[:i])  # the module or package that holds the private part
            if ".".join(parts[: i + 1]) in modules:  # a private module, e.g. control._utils
                if _package_dir(rel) != owner.replace(".", "/"):
                    v(f"private module {'.'.join(parts[: i + 1])} used outside {owner}/")
                elif any(_private(p) for p in parts[i + 1 :]):
                    v(f"private name of another module ({target})")
            elif here != owner:
                v(f"private name {parts[i]} of {owner} used by another module")
        if here is None:
            continue
        if _within(target, ("jaxgpis.cli",)) and not _within(here, ("jaxgpis.cli",)):
            v("nothing imports jaxgpis.cli")
        for rule, who, allowed in LAYERS:
            if _within(here, who) and not _within(target, allowed):
                v(f"{rule} (got {target})")
    return found


def python_files() -> list[str]:
    files = []
    for top in (PKG, "tests", "benchmarks", "examples"):
        files += [p.relative_to(ROOT).as_posix() for p in sorted((ROOT / top).rglob("*.py"))]
    return files


def all_modules() -> set[str]:
    return {module_name(p) for p in python_files() if p.startswith(PKG + "/")}


def check_tree() -> list[Violation]:
    modules = all_modules()
    found = []
    for rel in python_files():
        found += check_file((ROOT / rel).read_text(), rel, modules)
    return found


def test_layering():
    found = [v for v in check_tree() if (v.path, v.what) not in KNOWN]
    assert not found, f"{len(found)} layering violation(s):\n" + "\n".join(map(str, found))


def test_known_violations_still_exist():
    stale = KNOWN - {(v.path, v.what) for v in check_tree()}
    assert not stale, f"fixed, remove from KNOWN in tests/test_layering.py: {sorted(stale)}"


def test_checker_reports_violations():
    """The checker is not vacuous: a fake module with one violation of each rule is reported."""
    modules = all_modules()
    fake_core = """
import jaxgpis.sim.kinematic
from jaxgpis.numerics import safe_norm
from jaxgpis import cli
def f():
    from jaxgpis.strategies import policies  # a lazy import counts too
"""
    got = check_file(fake_core, "jaxgpis/gpis/fake.py", modules)
    rules = [v.rule for v in got]
    assert any("core imports only core" in r and "sim.kinematic" in r for r in rules), got
    assert any("core imports only core" in r and "strategies.policies" in r for r in rules), got
    assert any(r == "nothing imports jaxgpis.cli" for r in rules), got
    assert not any("numerics" in v.what for v in got), got  # the allowed import is not reported
    assert all(v.path == "jaxgpis/gpis/fake.py" and v.line > 0 for v in got)
    assert any(
        str(v).startswith("jaxgpis/gpis/fake.py:2: import jaxgpis.sim.kinematic") for v in got
    )

    fake_test = """
from jaxgpis.sim import kinematic
from jaxgpis.sim.ideal import _greedy_run
import jaxgpis.control._utils
import jaxgpis.sim.ideal as ideal
kinematic._MAX_WAYPOINTS, ideal.__doc__, ideal.greedy_run
"""
    got = check_file(fake_test, "tests/test_fake.py", modules)
    whats = sorted(v.what for v in got)
    assert whats == [
        "from jaxgpis.sim.ideal import _greedy_run",
        "import jaxgpis.control._utils",
        "kinematic._MAX_WAYPOINTS",
    ], got

    # private modules are fine from their own package directory, private names are not
    ok = "from jaxgpis.control._utils import as_matrix\nfrom . import _utils\n"
    assert check_file(ok, "jaxgpis/control/fake.py", modules) == []
    bad = "from jaxgpis.control._utils import _helper\n"
    assert [v.line for v in check_file(bad, "jaxgpis/control/fake.py", modules)] == [1]
    assert len(check_file(ok, "jaxgpis/sim/fake.py", modules)) == 2
    # control may import numerics, not gpis; shapes not control
    got = check_file("from jaxgpis.gpis import fit\n", "jaxgpis/control/fake.py", modules)
    assert [v.rule for v in got] == ["control imports only numerics + control (got jaxgpis.gpis)"]
    got = check_file("import jaxgpis\n", "jaxgpis/shapes/fake.py", modules)
    assert len(got) == 1 and "shapes" in got[0].rule
