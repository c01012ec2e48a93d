"""Security: ids from file metadata never escape OUT; no unsafe deserialisation or dynamic
code in the package; ``ttpipe query`` stays read-only.

(``tests/test_query.py`` already refuses COPY ... TO, ATTACH, INSTALL, LOAD, CREATE TABLE,
SET, PRAGMA, EXPORT, several statements and reads outside the dataset; the query cases here
are the ones it lacks. Tampered cache entries: tests/test_crash_safety.py.)
"""

from __future__ import annotations

import ast
import shutil
import warnings
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline import runner
from pipeline.cli import main
from pipeline.io import write_trial
from pipeline.query import QueryError, query
from tests.conftest import FIXTURES, ROOT
from tests.test_bad_inputs import GOOD, base_trial

#: (id field, value) from a hostile or careless recording.
UNSAFE = (
    ("participant", "../../escaped"),
    ("participant", "a/b"),
    ("participant", "/abs"),
    ("participant", "a\\b"),
    ("participant", "a\x00b"),
    ("participant", "a\x1b[2Jb"),
    ("participant", "line\nbreak"),
    ("participant", ".hidden"),
    ("participant", ".."),
    ("participant", "x" * 200),
    ("participant", "a=b"),  # hive partitioning: a second key=value in the folder name
    ("participant", "x%41y"),  # read back as xAy: two participants would merge
    ("session", ".."),
    ("session", "../s"),
    ("trial", "t/../../x"),
    ("trial", ".t"),
    ("trial", "-rf"),
)


def _tree(root: Path, skip: tuple[Path, ...] = ()) -> set[str]:
    out = set()
    for p in root.rglob("*"):
        if any(s == p or s in p.parents for s in skip):
            continue
        out.add(p.relative_to(root).as_posix())
    return out


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    """A run over one good trial and one trial per unsafe id, OUT nested two levels deep."""
    root = tmp_path_factory.mktemp("sec")
    inputs = root / "in"
    inputs.mkdir()
    shutil.copy(GOOD, inputs / "good.mcap")
    base = base_trial()
    files = {}
    for i, (field, value) in enumerate(UNSAFE):
        trial = base.with_info(**{field: value})
        if field != "trial":
            trial = trial.with_info(trial=f"hostile{i}")
        path = inputs / f"hostile{i}.mcap"
        write_trial(path, trial)
        files[(field, value)] = path.resolve()
    out = root / "a" / "b" / "out"
    before = _tree(root)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        summary = runner.run([inputs], out, jobs=1)
    after = _tree(root, skip=(out,))
    manifest = pq.read_table(summary.manifest).to_pandas()
    return root, out, summary, manifest, files, before, after


@pytest.mark.parametrize(("field", "value"), UNSAFE, ids=[f"{f}={v[:12]!r}" for f, v in UNSAFE])
def test_unsafe_id_fails_that_trial_with_unsafe_name_error(hostile, field, value):
    _, _, summary, manifest, files, _, _ = hostile
    path = files[(field, value)]
    rows = manifest[manifest.source == str(path)]
    assert len(rows) and set(rows.trial_status) == {"failed"}
    (err,) = [e for src, e in summary.failures if src == str(path)]
    # UnsafeNameError's message: file, channel = the id field, the problem
    assert err.startswith(f"{path}: channel {field}: {field} {value!r}"), err
    assert "it cannot become a path" in err
    o = next(o for o in summary.outcomes if o.source == str(path))
    assert o.status == "failed" and not o.n_frames  # its ids were refused before any work


def test_unsafe_id_message_is_in_the_manifest(hostile):
    _, _, _, manifest, files, _, _ = hostile
    path = files[("participant", "../../escaped")]
    rows = manifest[(manifest.source == str(path)) & (manifest.status == "failed")]
    assert len(rows) == 1 and "it cannot become a path" in rows.reason.iloc[0]


def test_nothing_is_written_outside_out(hostile):
    root, out, summary, _, _, before, after = hostile
    assert summary.ok == 1 and summary.failed == len(UNSAFE)
    # outside OUT only the folders leading to it appeared
    assert after - before == {"a", "a/b"}
    # inside OUT: only the good trial's partitions, nothing hidden but .ttpipe/.cache
    for p in out.rglob("*"):
        rel = p.relative_to(out)
        assert p.resolve().is_relative_to(out.resolve())
        assert not p.is_symlink()
        assert all(part not in ("..", "") for part in rel.parts)
        if rel.parts[0] not in (".ttpipe", ".cache"):
            assert not any(part.startswith(".") for part in rel.parts), rel
    parts = {p.name for p in out.glob("*/participant=*")}
    assert parts == {"participant=P01"}


def test_hostile_ids_in_the_cli_summary_cannot_inject_terminal_escapes(hostile, tmp_path, capsys):
    """The failure line shows the id with repr(): control characters are escaped."""
    _, _, _, _, files, _, _ = hostile
    path = files[("participant", "a\x1b[2Jb")]
    rc = main(["run", str(path), "--out", str(tmp_path / "out"), "-q", "-j1"])
    assert rc == runner.EXIT_PARTIAL
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\\x1b[2Jb" in err


# ------------------------------------------------------------------------------ source scan
#: Calls that deserialise arbitrary objects or run code, as (module, attribute) or builtins.
FORBIDDEN_ATTRS = {
    ("pickle", "load"), ("pickle", "loads"), ("pickle", "Unpickler"),
    ("cPickle", "load"), ("cPickle", "loads"), ("dill", "load"), ("dill", "loads"),
    ("cloudpickle", "load"), ("cloudpickle", "loads"), ("joblib", "load"),
    ("marshal", "load"), ("marshal", "loads"), ("shelve", "open"),
    ("yaml", "load"), ("yaml", "unsafe_load"), ("yaml", "full_load"), ("yaml", "load_all"),
    ("pd", "read_pickle"), ("pandas", "read_pickle"), ("os", "system"), ("os", "popen"),
}
FORBIDDEN_BUILTINS = {"eval", "exec", "compile", "__import__", "input"}
FORBIDDEN_IMPORTS = {"pickle", "cPickle", "dill", "cloudpickle", "marshal", "shelve", "yaml"}


def _violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import):
            found += [f"{where} import {a.name}" for a in node.names if a.name.split(".")[0] in FORBIDDEN_IMPORTS]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in FORBIDDEN_IMPORTS:
            found.append(f"{where} from {node.module} import ...")
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in FORBIDDEN_BUILTINS:
                found.append(f"{where} {f.id}()")
            elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
                if (f.value.id, f.attr) in FORBIDDEN_ATTRS:
                    found.append(f"{where} {f.value.id}.{f.attr}()")
            if isinstance(f, ast.Attribute) and f.attr == "load" and isinstance(f.value, ast.Name) \
                    and f.value.id in ("np", "numpy"):
                for kw in node.keywords:
                    if kw.arg == "allow_pickle" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                        found.append(f"{where} np.load(allow_pickle=...)")
            for kw in node.keywords:
                if kw.arg == "shell" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                    found.append(f"{where} subprocess shell=True")
    return found


def test_scanner_finds_what_it_looks_for(tmp_path):
    """The scan itself, on a file with every forbidden pattern (independent check)."""
    bad = ROOT / "tests" / "__scan_probe__.py"  # must be under ROOT for relative names
    src = ("import pickle\nimport yaml\nfrom marshal import loads\n"
           "pickle.loads(b'')\nyaml.load('x')\neval('1')\nexec('x=1')\nshelve.open('f')\n"
           "np.load('f', allow_pickle=True)\nsubprocess.run('ls', shell=True)\n")
    bad.write_text(src)
    try:
        found = _violations(bad)
    finally:
        bad.unlink()
    assert len(found) == 10, found


def test_no_unsafe_deserialisation_or_dynamic_code_in_the_package():
    files = [p for p in (ROOT / "pipeline").rglob("*.py") if not p.name.endswith("_pb2.py")]
    assert len(files) > 20
    found = [v for p in files for v in _violations(p)]
    assert not found, "\n".join(found)


# ------------------------------------------------------------------------------ query
@pytest.fixture(scope="module")
def run_out(tmp_path_factory):
    root = tmp_path_factory.mktemp("q")
    inputs = root / "in"
    shutil.copytree(FIXTURES / "sim", inputs, ignore=shutil.ignore_patterns("*.truth.parquet"))
    out = root / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert runner.run([inputs], out, jobs=1).exit_code == 0
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize(
    "sql",
    [
        "copy (select 1) to 'x.csv'",  # lower case
        "/* comment */ COPY (SELECT 1) TO 'x.csv'",
        "  \n\tCOPY angles TO 'x.parquet'",
        "COPY angles FROM 'x.csv'",
        "INSERT INTO cycles SELECT * FROM cycles",
        "DELETE FROM cycles",
        "UPDATE cycles SET included = false",
        "DROP VIEW cycles",
        "CREATE OR REPLACE VIEW cycles AS SELECT 1",
        "CREATE MACRO m(x) AS x",
        "CREATE SECRET s (TYPE s3, KEY_ID 'k', SECRET 's')",
        "DETACH memory",
        "CHECKPOINT",
        "CALL pragma_version()",
        "IMPORT DATABASE 'dump'",
        "RESET enable_external_access",
        "SELECT 1; SELECT 2",
        "WITH x AS (SELECT 1) SELECT * FROM x; DROP VIEW angles",
    ],
)
def test_query_refuses_more_writes_and_escapes(run_out, tmp_path, monkeypatch, sql):
    monkeypatch.chdir(tmp_path)
    before_out, before_cwd = _files(run_out), _files(tmp_path)
    with pytest.raises(QueryError, match="refused|exactly one"):
        query(run_out, sql)
    assert _files(run_out) == before_out and _files(tmp_path) == before_cwd


@pytest.mark.parametrize(
    "sql",
    [
        "SELECT * FROM read_parquet('{secret}')",
        "SELECT * FROM parquet_metadata('{secret}')",
        "SELECT * FROM read_json_auto('{secret_json}')",
        "SELECT * FROM read_blob('{secret_json}')",
        "SELECT * FROM read_parquet('https://example.invalid/x.parquet')",
        "SELECT * FROM read_csv('/proc/self/environ')",
        "SELECT getenv('HOME')",
        "SELECT * FROM read_parquet('{out}/.cache/*/*/*.parquet')",
        "SELECT * FROM read_text('{out}/.ttpipe/state.json')",
    ],
)
def test_query_cannot_read_outside_the_dataset(run_out, tmp_path, sql):
    secret = tmp_path / "secret.parquet"
    pq.write_table(pq.read_table(next((run_out / "cycles").rglob("*.parquet"))), secret)
    (tmp_path / "secret.json").write_text('{"a": 1}')
    sql = sql.format(secret=secret, secret_json=tmp_path / "secret.json", out=run_out)
    with pytest.raises(QueryError):
        query(run_out, sql)


def test_query_still_answers_on_the_dataset_and_the_manifest(run_out):
    t = query(run_out, "SELECT count(DISTINCT participant) AS n FROM angles")
    assert t.column("n")[0].as_py() == 2
    t = query(run_out, "SELECT count(DISTINCT source) AS n FROM runs WHERE trial_status = 'ok'")
    assert t.column("n")[0].as_py() == 4  # the four fixture trials
