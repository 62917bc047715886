"""Mission-file fuzzing (hypothesis): every file gives a Mission or one clear error.

Files are the shipped missions mutated (keys deleted, values replaced by wrong types, NaN,
inf, huge or negative numbers, empty or deeply nested containers, duplicate ids, unknown
keys), their text mangled (non-UTF-8 bytes, tabs, truncation, duplicate keys, YAML alias
bombs and self-referencing aliases), and random YAML documents and bytes. For each, the
loader and the CLI ``validate`` run in-process: a valid file loads and exits 0; an invalid
one raises :class:`MissionConfigError` whose one-line message starts with the file name
and names where (a key path that exists in the document, or a line/column), and the CLI
exits 2 with exactly that line on stderr. Nothing else may escape: no traceback.

Deterministic (``derandomize=True``) and well under a minute.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import re
from pathlib import Path
from typing import Any

import yaml
from helpers import MISSIONS
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_formation import cli
from gcs_formation.errors import MissionConfigError
from gcs_formation.mission.loader import format_key_path, load_mission

BASE_FILES = sorted(MISSIONS.glob("*.yaml"))
BASES = [yaml.safe_load(p.read_text()) for p in BASE_FILES]
TEXTS = [p.read_bytes() for p in BASE_FILES]
SETTINGS = settings(
    max_examples=400,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
_POSITION = re.compile(r"^line \d+, column \d+$")

WEIRD = [
    float("nan"),
    float("inf"),
    -float("inf"),
    1e308,
    -1e308,
    10**30,
    -(10**30),
    -1,
    0,
    -0.0,
    1,
    0.5,
    255,
    300,
    "",
    "ten",
    "NaN",
    "1e999",
    [],
    {},
    [None],
    [[]],
    {"x": 1},
    None,
    True,
    False,
    [1.0, 2.0],
    [1.0, 2.0, 3.0, 4.0],
    {"kind": "quantum"},
    "2001-13-45",
]


def _nodes(node: Any, loc: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every location in a parsed document (dict keys and list indices)."""
    out = [loc]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _nodes(v, (*loc, k))
    elif isinstance(node, list):
        for k, v in enumerate(node):
            out += _nodes(v, (*loc, k))
    return out


def _get(doc: Any, loc: tuple[Any, ...]) -> Any:
    for part in loc:
        doc = doc[part]
    return doc


def _deep(levels: int) -> Any:
    value: Any = 1.0
    for _ in range(levels):
        value = [value]
    return value


@st.composite
def mutated_documents(draw: st.DrawFn) -> bytes:
    """A shipped mission with 1-3 structural mutations, dumped back to YAML."""
    doc = copy.deepcopy(BASES[draw(st.integers(0, len(BASES) - 1))])
    for _ in range(draw(st.integers(1, 3))):
        locs = _nodes(doc)
        loc = locs[draw(st.integers(0, len(locs) - 1))]
        kind = draw(
            st.sampled_from(
                ["delete", "replace", "replace", "unknown_key", "duplicate_id", "deep", "grow", "typo"]
            )
        )
        vehicles = doc.get("vehicles") if isinstance(doc, dict) else None
        if kind == "duplicate_id" and isinstance(vehicles, list) and len(vehicles) > 1:
            if isinstance(vehicles[0], dict) and isinstance(vehicles[-1], dict):  # not mutated away
                vehicles[-1]["id"] = vehicles[0].get("id")
            continue
        if not loc:
            continue
        parent, key = _get(doc, loc[:-1]), loc[-1]
        if kind == "delete":
            del parent[key]
        elif kind == "replace":
            parent[key] = draw(
                st.one_of(
                    st.sampled_from(WEIRD),
                    st.integers(),
                    st.floats(),
                    st.text(max_size=8),
                    st.lists(st.floats(allow_nan=False), max_size=4),
                )
            )
        elif kind == "unknown_key" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["colour", "tau", "k_p_", "vehicle"]))] = 1
        elif kind == "deep":
            parent[key] = _deep(draw(st.integers(3, 120)))
        elif kind == "grow" and isinstance(parent[key], list):
            parent[key] = [*parent[key], parent[key][-1] if parent[key] else 0]
        elif kind == "typo" and isinstance(parent, dict) and isinstance(key, str):
            parent[key + "s"] = parent.pop(key)
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True).encode()


@st.composite
def mangled_texts(draw: st.DrawFn) -> bytes:
    """A shipped mission's bytes with a textual accident."""
    text = TEXTS[draw(st.integers(0, len(TEXTS) - 1))]
    lines = text.split(b"\n")
    k = draw(st.integers(0, len(lines) - 1))
    kind = draw(
        st.sampled_from(
            ["tab", "bytes", "truncate", "duplicate_key", "bomb", "cycle", "merge", "garbage", "bom"]
        )
    )
    if kind == "tab":
        lines[k] = b"\t" + lines[k]
    elif kind == "bytes":
        lines[k] += draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\xe2\x82", b"\x00", b"\x80abc"]))
    elif kind == "truncate":
        return text[: draw(st.integers(0, len(text)))]
    elif kind == "duplicate_key":
        top = [ln for ln in lines if ln and not ln.startswith((b" ", b"#", b"-"))]
        lines.append(top[draw(st.integers(0, len(top) - 1))] if top else b"name: again")
    elif kind == "bomb":
        bomb = [b'lol0: &l0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
        bomb += [f"lol{i}: &l{i} [{','.join([f'*l{i - 1}'] * 9)}]".encode() for i in range(1, 9)]
        where = draw(st.sampled_from([b"vehicles: *l8", b"description: *l8", b"extra: *l8"]))
        lines = bomb + [ln for ln in lines if not ln.startswith(where.split(b":")[0] + b":")] + [where]
    elif kind == "cycle":
        lines = [ln for ln in lines if not ln.startswith(b"vehicles:")] + [b"vehicles: &v [*v]"]
    elif kind == "merge":
        lines += [b"base: &b {law: pigeon_apf}", b"formation2: {<<: *b, law: des_follower}"]
    elif kind == "garbage":
        lines[k] = draw(
            st.sampled_from(
                [
                    b"{{{",
                    b"]: [",
                    b"- - -",
                    b": :",
                    b"&",
                    b"*nope",
                    b"!!python/object:os.system x",
                    b"key: !!binary AAAA",
                    b"key: !!set {a, b}",
                    b"? [1, 2]\n: 3",
                    b"when: 2001-13-45",
                    b"big: " + b"9" * 5000,
                    b"name: yes",
                ]
            )
        )
    else:
        return b"\xef\xbb\xbf" + text
    return b"\n".join(lines)


_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=10))
random_yaml = st.recursive(
    _scalars,
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(st.one_of(st.text(max_size=8), st.integers()), children, max_size=4)
    ),
    max_leaves=20,
).map(lambda doc: yaml.safe_dump(doc).encode())
files = st.one_of(
    mutated_documents(), mutated_documents(), mangled_texts(), random_yaml, st.binary(max_size=200)
)


def _exists(doc: Any, key_path: str) -> bool:
    """Does ``key_path`` lead into ``doc``, part by part as the loader writes them (its
    last part may name a key or item missing from an existing mapping or list)?"""
    rest, node, first = key_path, doc, True
    while rest:
        if isinstance(node, dict):
            parts = [(k, ("" if first else ".") + format_key_path((k,), {k: None})) for k in node]
        elif isinstance(node, list):
            parts = [(i, f"[{i}]") for i in range(len(node))]
        else:
            return False  # a path through a scalar
        hits = [(k, text) for k, text in parts if rest.startswith(text)]
        if not hits:  # a missing key of a mapping, or a missing item of a list
            return isinstance(node, dict) or bool(re.fullmatch(r"\[\d+\]", rest))
        key, text = max(hits, key=lambda hit: len(hit[1]))
        node, rest, first = node[key], rest[len(text) :], False
    return True


def _run_cli(path: Path) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            cli.cli.main(["validate", str(path)], prog_name="gcs-formation", standalone_mode=True)
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


@SETTINGS
@given(content=files)
def test_every_file_loads_or_gives_one_clear_error(content: bytes, tmp_path_factory: Any) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "mission.yaml"
    path.write_bytes(content)
    try:
        load_mission(path)
    except MissionConfigError as exc:
        message = str(exc)
        assert message.startswith(f"{path}: "), message
        assert "\n" not in message and exc.file == str(path)
        assert exc.expected, message
        if exc.key_path and not _POSITION.match(exc.key_path):
            try:
                doc = yaml.safe_load(content.decode("utf-8"))
            except Exception:  # not our loader: only a key path we can follow is checked
                doc = None
            if isinstance(doc, dict):
                assert _exists(doc, exc.key_path), message
        else:  # file-level problems say what is wrong with the file as a whole
            assert exc.key_path or re.search(r"empty|mapping at the top level|cannot read", exc.expected), (
                message
            )
        code, out, err = _run_cli(path)
        assert (code, out) == (2, ""), (code, out, err)
        assert err == f"error: {message}\n", err
    else:
        code, out, err = _run_cli(path)
        assert code == 0 and err == "" and ": ok (" in out, (code, out, err)


def test_the_shipped_missions_are_valid_fuzz_seeds() -> None:
    for path in BASE_FILES:
        assert _run_cli(path)[0] == 0


@given(value=st.sampled_from(WEIRD))
@settings(max_examples=len(WEIRD), deadline=None, derandomize=True)
def test_every_weird_value_in_a_number_slot_is_named(value: Any) -> None:
    """A replaced float names its own key, whatever the replacement."""
    from gcs_formation.mission.loader import parse_mission

    doc = copy.deepcopy(BASES[0])
    doc.get("outputs", {}).pop("snapshot_times_s", None)
    doc["timing"]["duration_s"] = value
    good = (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value >= doc["timing"]["law_period_s"]
    )
    try:
        parse_mission(doc, "w.yaml")
    except MissionConfigError as exc:
        assert exc.key_path.startswith("timing"), str(exc)
    else:
        assert good, value


# ------------------------------------------------------------- what the fuzzing found


def _error(tmp_path: Path, content: bytes) -> MissionConfigError:
    path = tmp_path / "found.yaml"
    path.write_bytes(content)
    try:
        load_mission(path)
    except MissionConfigError as exc:
        assert _run_cli(path)[0] == 2
        return exc
    raise AssertionError("expected a MissionConfigError")


def _diamond(**changes: Any) -> bytes:
    doc = copy.deepcopy(BASES[[p.name for p in BASE_FILES].index("diamond.yaml")])
    for dotted, value in changes.items():
        *head, last = dotted.split("__")
        node = doc
        for part in head:
            node = node[int(part)] if isinstance(node, list) else node[part]
        node[int(last) if isinstance(node, list) else last] = value
    return yaml.safe_dump(doc, sort_keys=False).encode()


def test_a_yaml_boolean_is_not_read_as_a_number(tmp_path: Path) -> None:
    exc = _error(tmp_path, _diamond(vehicles__0__id=True))  # pydantic alone reads it as id 1
    assert exc.key_path == "vehicles[0].id" and "boolean" in exc.expected


def test_a_key_given_twice_is_refused_with_its_line(tmp_path: Path) -> None:
    exc = _error(tmp_path, b"schema_version: 1\nname: a\nname: b\n")
    assert exc.key_path == "line 3, column 1" and "duplicate key 'name'" in exc.expected


def test_alias_bombs_and_cycles_are_refused_quickly(tmp_path: Path) -> None:
    bomb = [b'l0: &l0 ["x","x","x","x","x","x","x","x","x"]']
    bomb += [f"l{i}: &l{i} [{','.join([f'*l{i - 1}'] * 9)}]".encode() for i in range(1, 9)]
    exc = _error(tmp_path, b"\n".join([*bomb, b"vehicles: *l8"]))
    assert "expands to more than" in exc.expected
    exc = _error(tmp_path, b"schema_version: 1\nvehicles: &v [*v]\n")
    assert exc.key_path == "vehicles[0]" and "cyclic" in exc.expected


def test_deep_nesting_bad_dates_and_huge_integers_have_positions(tmp_path: Path) -> None:
    exc = _error(tmp_path, b"name: " + b"[" * 500 + b"]" * 500)
    assert exc.key_path.startswith("line 1, column") and "nested deeper" in exc.expected
    exc = _error(tmp_path, b"name: x\nwhen: 2001-13-45\n")
    assert exc.key_path == "line 2, column 7" and "month must be in 1..12" in exc.expected
    exc = _error(tmp_path, b"seed: " + b"9" * 5000)
    assert exc.key_path == "line 1, column 7" and "invalid value" in exc.expected


def test_non_utf8_bytes_and_forbidden_characters_have_positions(tmp_path: Path) -> None:
    exc = _error(tmp_path, b"name: ok\nname2: caf\xe9\n")
    assert exc.key_path == "line 2, column 11" and "UTF-8" in exc.expected
    exc = _error(tmp_path, b"name: a\x00b\n")
    assert exc.key_path == "line 1, column 8" and "not allowed" in exc.expected


def test_missing_vector_items_say_how_many(tmp_path: Path) -> None:
    exc = _error(tmp_path, _diamond(vehicles__1__initial__position_ned_m=[]))
    assert exc.key_path == "vehicles[1].initial.position_ned_m"
    assert exc.expected.startswith("expected at least 3 item(s), got []")


def test_numeric_mapping_keys_are_written_as_keys(tmp_path: Path) -> None:
    doc = yaml.safe_load(_diamond())
    doc["formation"].pop("shape")
    doc["formation"]["setpoints_body_m"] = {2: [20.0, 0.0], 3: [10.0], 4: [10.0, 10.0]}
    exc = _error(tmp_path, yaml.safe_dump(doc).encode())
    assert exc.key_path == "formation.setpoints_body_m.3", str(exc)
