"""The package carries what it needs: data and C sources found inside it, nothing read from outside."""

import ast
import hashlib
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from nsomo_cosim import resources

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nsomo_cosim", "plants", "analysis", "fmus")

#: first 16 hex digits of the sha256 published with the M0609 data set (its README), an
#: independent record of the files' content
PUBLISHED_SHA256_PREFIX = {"doosan_m0609/free_random.csv.gz": "115ed632e290affb",
                           "doosan_m0609/free_joint.csv.gz": "8d7907fbf93f3d5f"}


def _modules():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def _climbs_out(src: str):
    """Places where a module names the sibling shared/ folder or climbs out with parents[...]."""
    hits = []
    tree = ast.parse(src)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if re.search(r"(^|[/\\.])shared([/\\]|$)", node.value) or node.value == "shared":
                hits.append(f"line {node.lineno}: string {node.value[:60]!r}")
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute) and node.value.attr == "parents":
            hits.append(f"line {node.lineno}: .parents[...]")
    return hits


def test_no_package_module_reads_outside_the_package():
    bad = {str(f.relative_to(ROOT)): h for f in _modules() if (h := _climbs_out(f.read_text()))}
    assert not bad, f"modules that reach outside the package: {bad}"


@pytest.mark.parametrize("src, expect", [
    ('P = Path(__file__).resolve().parents[3] / "x"', True),
    ('D = "../shared/data/panda"', True),
    ('D = ROOT / "shared" / "data"', True),
    ('"""Small validators shared by parameter dataclasses."""', False),
    ('x = self.parents', False),
])
def test_the_outside_check_catches_what_it_names(src, expect):
    assert bool(_climbs_out(src)) is expect


def test_packaged_data_match_manifest_and_published_digests():
    ok = resources.verify_data()
    man = resources.manifest()
    assert set(ok) == set(man) and len(man) >= 14
    for rel, prefix in PUBLISHED_SHA256_PREFIX.items():
        assert man[rel]["sha256_of_content"].startswith(prefix)
    # every data file on disk is in the manifest, and every data set has a README with its provenance
    root = resources.data_path()
    on_disk = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()
               and p.suffix in (".gz", ".json", ".urdf") and p.name != "MANIFEST.json"}
    assert on_disk == set(man)
    for name in resources.datasets():
        text = resources.data_path(name, "README.md").read_text()
        assert "Provenance" in text or "Recorded" in text, name
        assert "icence" in text, f"{name}/README.md states no licence"


def test_corrupt_data_is_refused(tmp_path, monkeypatch):
    root = tmp_path / "data"
    (root / "x").mkdir(parents=True)
    (root / "x" / "a.json").write_text("{}")
    digest = hashlib.sha256(b"{ }").hexdigest()
    (root / "MANIFEST.json").write_text(f'{{"x/a.json": {{"sha256_of_content": "{digest}", "bytes": 3}}}}')
    monkeypatch.setattr(resources, "_data_root", lambda: root)
    with pytest.raises(ValueError, match="x/a.json is corrupt"):
        resources.verify_data()
    with pytest.raises(FileNotFoundError, match="not found"):
        resources.data_path("nope.json")


def test_resources_resolve_inside_the_installed_packages():
    import nsomo_cosim
    from nsomo_cosim import fmus

    assert resources.data_path("panda_gaz2019", "parameters.json").is_relative_to(Path(nsomo_cosim.__file__).parent)
    src = resources.fmu_sources()
    assert src == Path(fmus.__file__).parent and (src / "observer" / "model.c").is_file()


def test_missing_fmu_sources_are_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("NSOMO_FMU_SOURCES", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="FMU C sources not found"):
        resources.fmu_sources()


@pytest.mark.slow
def test_wheel_carries_data_and_c_sources(tmp_path):
    """Build the wheel as a user would (from a copy of the tree, so no stale build/ folder helps) and look inside."""
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "build", "dist", "*.egg-info", "runs",
                                                             "__pycache__", ".*_cache"))
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(src)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
    (whl,) = tmp_path.glob("nsomo_cosim-*.whl")
    names = set(zipfile.ZipFile(whl).namelist())
    for rel in resources.manifest():
        assert f"nsomo_cosim/data/{rel}" in names, rel
    sources = [f.relative_to(ROOT).as_posix() for f in (ROOT / "fmus").rglob("*")
               if f.suffix in (".c", ".h", ".cpp", ".mo") or f.name == "README.md"]
    assert len(sources) >= 20 and "fmus/panda_loop/panda_loop.c" in sources
    for name in (*("nsomo_cosim/" + s for s in sources),  # every C source, header and Modelica file, a new folder's too
                 "nsomo_cosim/data/MANIFEST.json", "nsomo_cosim/data/panda_gaz2019/README.md",
                 "nsomo_cosim/analysis/scenarios/paper-2dof.toml", "nsomo_cosim/analysis/scenarios/sweep-nsomo.toml",
                 "nsomo_cosim/analysis/studies/panda_gaz2019.toml",
                 "nsomo_cosim/plants/panda/gaz_log.py", "nsomo_cosim/plants/panda/loop.py",
                 "nsomo_cosim/plants/panda/bottle.py"):
        assert name in names, name
    # one installed import name: the plants, experiments and C sources install inside nsomo_cosim
    tops = {n.split("/")[0] for n in names}
    (dist,) = [t for t in tops if t.endswith(".dist-info")]
    assert tops == {"nsomo_cosim", dist}, tops
    entry = zipfile.ZipFile(whl).read(f"{dist}/entry_points.txt").decode()
    assert "nsomo-cosim = nsomo_cosim.analysis.cli:console" in entry
    # the licence of the code, and the licences of the packaged data beside it
    (lic,) = [n for n in names if n.endswith(".dist-info/licenses/LICENSE")]
    assert "MIT License" in zipfile.ZipFile(whl).read(lic).decode()
    (data,) = [n for n in names if n.endswith(".dist-info/licenses/DATA-LICENSES.md")]
    text = zipfile.ZipFile(whl).read(data).decode()
    for folder in resources.datasets():
        assert f"nsomo_cosim/data/{folder}/" in text, folder
    assert "GPL-3.0" in text


def test_panda_log_from_a_user_folder_equals_the_packaged_copy(tmp_path):
    """--data DIR (uncompressed originals) keeps working and reads the same numbers."""
    import gzip

    import numpy as np

    from nsomo_cosim.plants.panda.gaz_log import gaz_dir, load_gaz_log

    for f in gaz_dir().glob("exciting_traj_*.txt.gz"):
        (tmp_path / f.name[:-3]).write_bytes(gzip.decompress(f.read_bytes()))
    a, b = load_gaz_log(), load_gaz_log(tmp_path)
    for k in ("t", "q", "dq", "tau"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert a.t.size == 20544
    (tmp_path / "exciting_traj_time.txt").unlink()
    with pytest.raises(FileNotFoundError, match="exciting_traj_time"):
        load_gaz_log(tmp_path)
