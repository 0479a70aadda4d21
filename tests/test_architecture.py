"""The layering rules of the package, checked on its source (issue 8).

``control/`` is the loop and its controllers: it talks to a plant only through the plant
contract (:mod:`magprobe.plant`) and must not depend on the digital twin, the run-log
I/O or the calibration code.  The walk reads every module's imports with :mod:`ast`
(module-level and function-level, absolute and relative), so a lazy import inside a
function is caught too.
"""

import ast
from pathlib import Path

import pytest

import magprobe as mp

PACKAGE = Path(mp.__file__).resolve().parent
FORBIDDEN_FOR_CONTROL = ("magprobe.twin", "magprobe.io", "magprobe.calibration")


def module_name(path: Path, root: Path = PACKAGE) -> str:
    """Dotted module name of a source file under the package root."""
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every module an import statement in ``source`` can load (absolute names).

    ``from X import a`` yields ``X`` and ``X.a`` (``a`` may be a submodule);
    relative imports are resolved against ``module``.
    """
    package = module if is_package else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            out.add(target)
            out.update(f"{target}.{alias.name}" for alias in node.names)
    return out


def violations(modules: set[str], forbidden=FORBIDDEN_FOR_CONTROL) -> list[str]:
    return sorted(m for m in modules
                  if any(m == f or m.startswith(f + ".") for f in forbidden))


def test_import_walk_resolves_relative_and_lazy_imports():
    src = ("from ..twin import Twin\n"
           "from .. import io\n"
           "import magprobe.calibration.psd\n"
           "def f():\n    from ..calibration.psd import optimal_trapping\n"
           "from ..schema import Flags\nfrom .safety import SafetyMonitor\n")
    found = imported_modules(src, "magprobe.control.loop")
    assert set(violations(found)) == {"magprobe.twin", "magprobe.twin.Twin", "magprobe.io",
                                      "magprobe.calibration.psd",
                                      "magprobe.calibration.psd.optimal_trapping"}
    assert "magprobe.schema" in found and "magprobe.control.safety" in found
    # inside a package's __init__, "." is the package itself
    assert "magprobe.control.loop" in imported_modules("from .loop import run_loop",
                                                       "magprobe.control", is_package=True)


def test_control_imports_nothing_from_twin_io_or_calibration():
    files = sorted((PACKAGE / "control").rglob("*.py"))
    assert len(files) >= 4
    bad = {}
    for path in files:
        name = module_name(path)
        found = imported_modules(path.read_text(encoding="utf-8"), name,
                                 is_package=path.name == "__init__.py")
        if violations(found):
            bad[str(path.relative_to(PACKAGE))] = violations(found)
    assert not bad, f"control/ must not import twin/, io/ or calibration/: {bad}"


def test_twin_implements_the_plant_contract(fast_twin_config):
    twin = mp.Twin(fast_twin_config, seed=0)
    assert isinstance(twin, mp.Plant)
    m = twin.measure()
    assert isinstance(m, mp.Measurement) and m.truth is not None
    assert twin.n_poles == 6 and twin.drive in ("current", "hall")


def test_plant_protocol_rejects_an_incomplete_plant():
    class NoAdvance:
        camera_period = 1e-3
        n_poles = 6
        drive = "current"

        def measure(self): ...

        def apply(self, inputs): ...

        def zero_currents(self): ...

    assert not isinstance(NoAdvance(), mp.Plant)


@pytest.mark.parametrize("name", ["twin", "io", "calibration"])
def test_forbidden_packages_exist(name):
    # the rule above would pass vacuously if a package were renamed
    assert (PACKAGE / name / "__init__.py").is_file()
