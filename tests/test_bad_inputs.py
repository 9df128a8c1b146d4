"""Bad inputs end as one-line errors (issue 19): every CLI command, listed from the app itself so that
a new command is covered too, and a table of specific bad inputs, each must exit with code 2, print
one ``error: ...`` line and no traceback."""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
from typer.testing import CliRunner, Result

from demospace.cli import app
from demospace.config import parse_override, read_yaml
from demospace.data import Normalizer, Trajectories, load
from demospace.errors import ConfigError, DataError, DemospaceError
from demospace.training.run_config import load_run_config, parse_run_config


def _commands(cmd: Any = None, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """Every leaf command of the app as (name path, command), e.g. (("robot", "plan"), cmd)."""
    cmd = typer.main.get_command(app) if cmd is None else cmd
    if hasattr(cmd, "commands"):
        for name, sub in sorted(cmd.commands.items()):
            yield from _commands(sub, (*path, name))
    else:
        yield path, cmd


COMMANDS = dict(_commands())


def _required(cmd: Any) -> tuple[list[Any], list[Any]]:
    args = [p for p in cmd.params if p.param_type_name == "argument" and p.required]
    opts = [p for p in cmd.params if p.param_type_name == "option" and p.required]
    return args, opts


@pytest.fixture
def invoke(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Run the CLI in-process in an empty working directory with an empty library."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("DEMOSPACE_LIBRARY", str(tmp_path / "library"))
    runner = CliRunner()

    def run(*args: str) -> Result:
        return runner.invoke(app, list(args))
    return run


def assert_one_line_error(result: Result, fragment: str = "") -> None:
    """Exit code 2, no traceback, no unhandled exception, and (for our errors) one `error:` line."""
    out = result.output
    assert result.exit_code == 2, f"exit {result.exit_code}: {out}\n{result.exception!r}"
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in out, out
    if fragment:
        errors = [line for line in out.splitlines() if line.startswith("error:")]
        assert len(errors) == 1, out
        after = out.split(errors[0], 1)[1]
        assert not after.strip(), f"more output after the error line: {after!r}"
        assert fragment in errors[0], out


def test_the_table_lists_the_commands() -> None:
    assert {("train",), ("evaluate",), ("sample",), ("info",), ("data",), ("export-onnx",), ("robot", "plan"),
            ("library", "add")} <= set(COMMANDS)


@pytest.mark.parametrize("name", sorted(COMMANDS), ids=" ".join)
def test_every_command_refuses_a_missing_path(name: tuple[str, ...], invoke, tmp_path: Path) -> None:
    """Each required argument a path that does not exist (and required options a word): a one-line error."""
    args, opts = _required(COMMANDS[name])
    if not args:
        pytest.skip(f"{' '.join(name)} takes no required argument (covered by the unknown-option test)")
    missing = str(tmp_path / "does-not-exist")
    argv = [*name, *[missing for _ in args]]
    for opt in opts:
        argv += [opt.opts[0], "x"]
    assert_one_line_error(invoke(*argv), "error:")


@pytest.mark.parametrize("name", sorted(COMMANDS), ids=" ".join)
def test_every_command_refuses_an_unknown_option(name: tuple[str, ...], invoke) -> None:
    result = invoke(*name, "--no-such-option")
    assert_one_line_error(result)
    assert "No such option" in result.output


# --- a small model folder and data files --------------------------------------------------------


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A PCA model folder (2 channels), a beta-VAE trained on a 7-channel file that stores its
    normalisation, a 3-channel CSV folder, and bad config files."""
    root = tmp_path_factory.mktemp("bad_inputs")
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 30)
    two = np.stack([np.stack([t, a * np.sin(2 * np.pi * t)], 1) for a in rng.uniform(0.5, 1.5, 10)])
    np.savez(root / "two.npz", train=two)
    np.savez(root / "seven.npz", train=rng.normal(size=(10, 30, 7)), pose_mean=np.zeros((1, 7)),
             pose_scaling=np.ones((1, 7)))
    np.savez(root / "complex.npz", train=two + 1j)
    (root / "csv3").mkdir()
    for i in range(3):
        rows = "".join(f"{k / 10},{np.sin(k + i)},{np.cos(k)},{k}\n" for k in range(20))
        (root / "csv3" / f"d{i}.csv").write_text("t,x,y,z\n" + rows)
    runner = CliRunner()
    for name, family, data in (("pca", "pca", "two.npz"), ("vae7", "beta_vae", "seven.npz")):
        cfg = root / f"{name}.yaml"
        cfg.write_text(f"data: {{source: {root / data}, n_steps: 200}}\n"
                       f"model: {{family: {family}, latent_dim: 2}}\n"
                       "train: {steps: 2, batch_size: 4, tensorboard: false, progress: false}\n"
                       f"out: {root / name}\n")
        result = runner.invoke(app, ["train", str(cfg)])
        assert result.exit_code == 0, result.output
    bad = root / "bad_version"
    bad.mkdir()
    for f in (root / "pca").iterdir():
        if f.is_file():
            (bad / f.name).write_bytes(f.read_bytes())
    cfg = json.loads((bad / "config.json").read_text())
    (bad / "config.json").write_text(json.dumps({**cfg, "format_version": "one"}))
    (root / "scalar.yaml").write_text("5\n")
    (root / "list.yaml").write_text("[1, 2]\n")
    (root / "model5.yaml").write_text(f"data: {{source: {root / 'two.npz'}}}\nmodel: 5\n")
    (root / "tag.yaml").write_text("model: !!python/object/apply:os.system ['echo constructed']\n")
    return {"root": root, "pca": root / "pca", "vae7": root / "vae7", "csv3": root / "csv3",
            "bad_version": bad, "complex": root / "complex.npz", "config": root / "pca.yaml"}


BAD_INPUTS: list[tuple[str, list[str], str]] = [
    # (id, argv with {name} placeholders for the `files` fixture, fragment of the error line)
    ("config-scalar", ["train", "{root}/scalar.yaml"], "expected a mapping with sections"),
    ("config-list", ["train", "{root}/list.yaml"], "got list [1, 2]"),
    ("config-model-5", ["train", "{root}/model5.yaml"], "section 'model' must be a mapping"),
    ("set-model-5", ["train", "{config}", "--set", "model=5"], "section 'model' must be a mapping"),
    ("set-unparseable", ["train", "{config}", "--set", "model.latent_dim=[1"], "is not valid YAML"),
    ("set-python-tag", ["train", "{config}", "--set", "model.latent_dim=!!python/object:os.system"],
     "is refused"),
    ("config-python-tag", ["train", "{root}/tag.yaml"], "is refused"),
    ("seed-2**70", ["train", "{config}", "--out", "{root}/never", "--seed", str(2**70)], "train.seed"),
    ("seed-negative", ["train", "{config}", "--out", "{root}/never", "--seed", "-1"], "0 and 2**63-1"),
    ("set-int-overflow", ["train", "{config}", "--out", "{root}/never", "--set", f"train.batch_size={2**70}"],
     "does not fit in 64 bits"),
    ("format-version-info", ["info", "{bad_version}"], "\"format_version\" is 'one', not an integer"),
    ("format-version-evaluate", ["evaluate", "{bad_version}", "{root}/two.npz"], "not an integer"),
    ("evaluate-7-on-3-channels", ["evaluate", "{vae7}", "{csv3}"], "(N, T, 7)"),
    ("sample-random-negative", ["sample", "{pca}", "--random", "-1"], "--random -1"),
    ("sample-seed-negative", ["sample", "{pca}", "--random", "2", "--seed", "-1"], "--seed -1"),
    ("sample-z-nan", ["sample", "{pca}", "--z", "nan,0"], "not a finite number"),
    ("export-onnx-opset-1", ["export-onnx", "{pca}", "--opset", "1"], "--opset 1"),
    ("robot-plan-center-nan", ["robot", "plan", "{pca}", "--center", "nan,0,0"], "not a finite number"),
    ("data-complex", ["data", "{complex}"], "complex numbers"),
    ("data-too-many-steps", ["data", "{root}/two.npz", "{steps_flag}", "10000000"], "more than the limit"),
]
#: `data`'s resampling flag (--steps, renamed --timesteps by issue 19)
STEPS_FLAG = next(o for p in COMMANDS[("data",)].params for o in p.opts if o in ("--timesteps", "--steps"))


@pytest.mark.parametrize(("argv", "fragment"), [c[1:] for c in BAD_INPUTS], ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_a_one_line_error(argv: list[str], fragment: str, files: dict[str, Path], invoke) -> None:
    result = invoke(*[a.format(**files, steps_flag=STEPS_FLAG) for a in argv])
    assert_one_line_error(result, fragment)
    assert "constructed" not in result.output
    assert not (files["root"] / "never").exists()


# --- the same checks below the CLI ------------------------------------------------------------------


@pytest.mark.parametrize("raw", [5, [1, 2], "text", {"model": 5, "data": {"source": "x"}},
                                 {"model": {"family": ["pca"]}}, {1: "a", "b": 2},
                                 {"model": {"family": "pca"}, "data": {"source": "x"}, "out": None}])
def test_parse_run_config_refuses_shapes(raw: Any) -> None:
    with pytest.raises(ConfigError):
        parse_run_config(raw)


@pytest.mark.parametrize(("override", "fragment"), [
    ("train.seed=-1", "train.seed: -1 is out of range"),
    (f"train.seed={2**63}", "between 0 and 2**63-1"),
    ("data.split_seed=-2", "data.split_seed"),
    (f"model.latent_dim={2**64}", "does not fit in 64 bits"),
    ("model..beta=1", "no empty parts"),
])
def test_run_config_ranges(tmp_path: Path, override: str, fragment: str) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_text("data: {source: lasa:Angle}\nmodel: {family: pca, latent_dim: 2}\n")
    with pytest.raises(ConfigError, match=fragment.replace("*", r"\*").replace(".", r"\.")):
        load_run_config(cfg, [override])
    load_run_config(cfg, [f"train.seed={2**63 - 1}"])  # the top of the range is fine


def test_yaml_errors_are_one_line(tmp_path: Path) -> None:
    for value in ("[1", "{a: 1", "!!python/object:os.system", "a: b: c"):
        with pytest.raises(ConfigError) as info:
            parse_override(f"model.x={value}")
        assert "\n" not in str(info.value)
    bad = tmp_path / "bad.yaml"
    bad.write_text("data: [1\nmodel: {}\n")
    with pytest.raises(ConfigError, match="line") as info:
        read_yaml(bad)
    assert "\n" not in str(info.value)
    bad.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="not a text file"):
        read_yaml(bad)


def test_complex_arrays_are_refused_everywhere(tmp_path: Path) -> None:
    z = np.ones((3, 20, 2)) + 1j
    files = {"a.npz": {"train": z}, "b.npz": {"demo_0": z[0], "demo_1": z[1]},
             "c.npz": {"train": z, "pose_mean": np.zeros((1, 2)), "pose_scaling": np.ones((1, 2))},
             "d.npz": {"train": z.real, "pose_mean": np.zeros((1, 2)) + 1j, "pose_scaling": np.ones((1, 2))}}
    with warnings.catch_warnings():
        warnings.simplefilter("error", np.exceptions.ComplexWarning)  # refused, not silently cast
        for name, arrays in files.items():
            np.savez(tmp_path / name, **arrays)
            with pytest.raises(DataError, match="complex"):
                load(tmp_path / name)
        with pytest.raises(DataError, match="complex"):
            Trajectories(z, ("x", "y"))
        with pytest.raises(DataError, match="complex"):
            Trajectories.from_recordings(list(z.real), timestamps=[np.arange(20) + 0j] * 3)
        with pytest.raises(DataError, match="complex"):
            Normalizer().fit(z)


def test_resampling_size_is_bounded() -> None:
    recs = [np.zeros((5, 2))] * 4
    with pytest.raises(DataError, match=r"4 demonstrations x 10000000 steps x 2 channels = 80,000,000 values"):
        Trajectories.from_recordings(recs, n_steps=10_000_000)
    assert Trajectories.from_recordings(recs, n_steps=1000).n_steps == 1000


def test_errors_are_demospace_errors() -> None:
    from demospace.cli_support import parse_floats
    from demospace.library.onnx_export import check_opset
    from demospace.sampling import sample_latents

    for call in (lambda: parse_floats("inf", "--x"), lambda: check_opset(1), lambda: check_opset(10_000),
                 lambda: sample_latents(2, (), -1), lambda: sample_latents(2, (), 2, seed=-1)):
        with pytest.raises(DemospaceError):
            call()
    check_opset(None)
    check_opset(18)
