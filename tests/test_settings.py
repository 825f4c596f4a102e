"""posenet_hybrid/settings.py: strict settings, and resolve (defaults < YAML < --set)."""

from dataclasses import dataclass
from typing import ClassVar, Literal

import pytest

from posenet_hybrid.errors import ConfigError
from posenet_hybrid.settings import YAMLSettings, parse_overrides, resolve, type_ok


@dataclass
class Toy(YAMLSettings):
    SECTION: ClassVar[str] = "toy"

    rate: float = 0.5
    steps: int = 3
    name: str = "a"
    on: bool = True
    sigma: float | None = None
    kind: Literal["x", "y"] = "x"
    sizes: list[int] | None = None

    def __post_init__(self):
        if self.steps < 1:
            raise ConfigError(f"steps must be ≥ 1, got {self.steps}")


def write(tmp_path, text, name="toy.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_without_file_or_overrides():
    assert resolve(Toy) == Toy()
    assert resolve(Toy, None, []) == Toy() and resolve(Toy, None, None) == Toy()


def test_yaml_overrides_only_what_it_names(tmp_path):
    p = write(tmp_path, "toy:\n  steps: 7\n  sigma: 0.1\n")
    assert resolve(Toy, p) == Toy(steps=7, sigma=0.1)
    assert resolve(Toy, write(tmp_path, "rate: 2\n", "flat.yaml")) == Toy(rate=2)  # no section
    assert resolve(Toy, write(tmp_path, "toy:\n", "empty.yaml")) == Toy()


def test_precedence_set_over_yaml_over_defaults(tmp_path):
    p = write(tmp_path, "toy:\n  steps: 7\n  name: file\n")
    got = resolve(Toy, p, ["name=cli", "sigma=null", "on=false", "sizes=[1, 2]", "rate=1.0e-3"])
    assert got == Toy(steps=7, name="cli", on=False, sizes=[1, 2], rate=1e-3)
    assert resolve(Toy, p, ["steps=2", "steps=9"]).steps == 9  # the last one wins
    assert resolve(Toy, p, {"steps": 4}).steps == 4  # a mapping works like --set


@pytest.mark.parametrize("item, words", [
    ("bogus=1", ["--set bogus=1", "bogus", "known", "rate", "steps"]),
    ("steps=2.5", ["--set steps=2.5", "toy.steps must be int", "2.5"]),
    ("steps=many", ["toy.steps must be int", "'many'"]),
    ("on=1", ["toy.on must be bool"]),
    ("rate=abc", ["toy.rate must be float"]),
    ("rate=1e-3", ["1.0e-3"]),  # YAML's string, with the hint
    ("rate=.nan", ["toy.rate"]),
    ("kind=z", ["toy.kind must be 'x' | 'y'"]),
    ("sizes=[1, b]", ["toy.sizes must be list[int] | None"]),
    ("steps", ["KEY=VALUE"]),
    ("=3", ["KEY=VALUE"]),
    ("name=[1", ["not valid YAML"]),
])
def test_bad_overrides_are_config_errors(item, words):
    with pytest.raises(ConfigError) as e:
        resolve(Toy, None, [item])
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_bad_file_keys_and_types_name_the_file(tmp_path):
    p = write(tmp_path, "toy:\n  stepz: 2\n")
    with pytest.raises(ConfigError, match=r"toy.yaml: unknown TOY settings \['stepz'\]; known: .*steps"):
        resolve(Toy, p, ["steps=2"])  # the file is checked even when --set gives the field
    with pytest.raises(ConfigError, match="toy.yaml: setting toy.rate must be float"):
        resolve(Toy, write(tmp_path, "toy:\n  rate: fast\n"))
    with pytest.raises(ConfigError, match="cannot read"):
        resolve(Toy, tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="not valid YAML"):
        resolve(Toy, write(tmp_path, "toy: [1\n"))


def test_range_checks_of_the_dataclass_run_on_the_merged_values(tmp_path):
    p = write(tmp_path, "toy:\n  steps: 0\n")
    with pytest.raises(ConfigError, match="toy.yaml.*steps must be ≥ 1"):
        resolve(Toy, p)
    assert resolve(Toy, p, ["steps=1"]).steps == 1  # --set repairs the file's value
    with pytest.raises(ConfigError, match="--set: steps must be ≥ 1"):
        resolve(Toy, None, ["steps=0"])


def test_parse_overrides_values_are_yaml():
    with pytest.raises(ConfigError, match="toy.name must be str"):
        parse_overrides(Toy, ["name=3"])
    assert parse_overrides(Toy, ["name='3'", "sizes=[]", "sigma=2"]) == {"name": "3", "sizes": [],
                                                                         "sigma": 2}
    assert parse_overrides(Toy, "steps=5") == {"steps": 5}
    assert parse_overrides(Toy, ["name="]) == {"name": ""}


def test_load_copies_an_instance_and_to_dict_round_trips():
    t = Toy(steps=5)
    c = Toy.load(t)
    assert c == t and c is not t
    assert Toy.from_dict(t.to_dict()) == t


def test_type_ok():
    assert type_ok(1, float) and not type_ok(True, float) and not type_ok(True, int)
    assert type_ok("a", Literal["a", "b"]) and not type_ok("c", Literal["a", "b"])
    assert not type_ok(1, Literal[True]) and type_ok(True, Literal[True])
    assert type_ok([1, 2], list[int]) and not type_ok([1, "x"], list[int]) and not type_ok(1, list[int])
    assert type_ok((1.0, 2), tuple[float, ...]) and type_ok(None, int | None)


def test_the_tracker_configs_resolve():
    from pathlib import Path

    from posenet_hybrid.tracking.local import LHTConfig
    from posenet_hybrid.tracking.sampling import IKSTConfig

    root = Path(__file__).resolve().parent.parent
    lht = resolve(LHTConfig, root / "configs" / "lht.yaml", ["per_camera=20"])
    assert lht.per_camera == 20 and lht.jacobian == "analytic"
    ikst = resolve(IKSTConfig, root / "configs" / "ikst.yaml", ["noise=gaussian", "sigma=0.05"])
    assert (ikst.noise, ikst.sigma, ikst.n_particles) == ("gaussian", 0.05, 200)


def test_the_shipped_tracker_configs_equal_the_defaults():
    """Defaults are the product: configs/lht.yaml and configs/ikst.yaml write out the dataclass
    defaults (a user without --config gets the same tracker), so a changed default must be
    changed in both places."""
    from pathlib import Path

    from posenet_hybrid.tracking.local import LHTConfig
    from posenet_hybrid.tracking.sampling import IKSTConfig

    root = Path(__file__).resolve().parent.parent
    assert resolve(LHTConfig, root / "configs" / "lht.yaml") == LHTConfig()
    assert resolve(IKSTConfig, root / "configs" / "ikst.yaml") == IKSTConfig()
