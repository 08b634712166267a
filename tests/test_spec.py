import pytest

from regpipe import ComponentSpec, SpecError, parse_spec


@pytest.mark.parametrize(
    "text, name, params",
    [
        ("voxel", "voxel", {}),
        ("  voxel  ", "voxel", {}),
        ("voxel()", "voxel", {}),
        ("voxel(size=0.005)", "voxel", {"size": 0.005}),
        ("open3d-icp(max_iterations=3, kernel='huber')", "open3d-icp", {"max_iterations": 3, "kernel": "huber"}),
        ("x(a=None, b=True, c=-1e-3, d=[1, 2], e={'k': (1, 2)})", "x", {"a": None, "b": True, "c": -1e-3,
                                                                       "d": [1, 2], "e": {"k": (1, 2)}}),
        ("stanford.thing_2(a=1)", "stanford.thing_2", {"a": 1}),
    ],
)
def test_text_specs(text, name, params):
    spec = parse_spec(text)
    assert spec == ComponentSpec(name, params)


def test_mapping_and_round_trip():
    spec = parse_spec({"name": "voxel", "size": 0.01})
    assert spec == ComponentSpec("voxel", {"size": 0.01})
    assert parse_spec(str(spec)) == spec
    assert str(ComponentSpec("identity")) == "identity"


@pytest.mark.parametrize(
    "value, message",
    [
        ("voxel(size=__import__('os').getcwd())", "not a Python literal"),
        ("voxel(size=1+1)", "not a Python literal"),
        ("voxel(0.1)", "key=value"),
        ("voxel(**{'size': 1})", "key=value"),
        ("voxel(size=1, size=2)", "given twice"),
        ("voxel(size=", "NAME or NAME"),
        ("voxel(size=)", "cannot parse"),
        ("9voxel", "NAME or NAME"),
        ("", "NAME or NAME"),
        ({"size": 1}, "needs a 'name' key"),
        ({"name": 3}, "expected a component name"),
        (42, "expected a component spec"),
        ("random(n={[1]: 2})", "not a Python literal"),
        ("random(n={1, [2]})", "not a Python literal"),
        ("random(n=" + "-" * 5000 + "5)", "cannot parse"),
        ("random(n=" + "-" * 100_000 + "5)", "more than the 10000 allowed"),
        ("random(n=" + "[" * 3000 + "]" * 3000 + ")", "cannot parse|not a Python literal"),
        ("random(n=10)(ratio=0.5)", "one parameter list, no chained calls"),  # once ran ratio=0.5 alone
        ("random(n=10) # (ratio=0.5)", "one parameter list, no chained calls, attributes, subscripts or comments"),
    ],
)
def test_bad_specs(value, message):
    with pytest.raises(SpecError, match=message):
        parse_spec(value, where="pipelines.fast.sampler")


def test_errors_name_the_key_path():
    with pytest.raises(SpecError, match=r"^pipelines\.fast\.sampler: "):
        parse_spec("voxel(size=foo)", where="pipelines.fast.sampler")


def test_values_are_never_evaluated(tmp_path):
    marker = tmp_path / "evaluated"
    with pytest.raises(SpecError):
        parse_spec(f"voxel(size=open({str(marker)!r}, 'w'))")
    assert not marker.exists()
