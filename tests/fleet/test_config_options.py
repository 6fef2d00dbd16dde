"""Options derived from config dataclasses (fleet/cli/config_options.py): each option's default is
its field's, its help the field's comment, and a command given a flag is handed a config with that
value; the real commands keep the flags they had."""

from __future__ import annotations

import ast
import dataclasses
import re
import shlex
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from fleet.cli import agent_cmd, app, coordinator_cmd, demo_cmd, learn_cmd, sim_cmd
from fleet.cli.config_options import (
    SHELL_WORDS,
    ZERO_IS_NONE,
    ConfigOptions,
    Convert,
    Flag,
    field_default,
    field_option,
    source_fields,
    with_configs,
)
from fleet.cli.options import DEFAULT_DATA_DIR

runner = CliRunner()


@dataclass(kw_only=True)
class Knobs:
    # How many widgets to make,
    # counted twice.
    count: int = 3
    ratio: float = 0.5  # A share of the widgets.

    # Apart from the field by a blank line: not its help.

    label: str = "plain"
    # A field without a default is a required option.
    name: str
    # Arguments for a subprocess.
    words: list[str] = field(default_factory=lambda: ["-a", "b c"])
    # Widgets at most; None (0 on the command line): no limit.
    limit: int | None = 10
    # Make them loud.
    loud: bool = False
    # Where they go.
    where: Path = Path("here/there")
    # Tags to put on them (repeatable).
    tags: list[str] = field(default_factory=list)
    # Their share of the box, as a fraction.
    part: Fraction = field(default_factory=Fraction)

    def __post_init__(self) -> None:
        if self.ratio > 1:
            raise ValueError(f"a share is at most 1, not {self.ratio}")


def _tally() -> list[int]:
    return [1]


@dataclass
class Computed:
    third: float = 1 / 3
    table: dict[str, int] = field(default_factory=dict)
    tally: list[int] = field(default_factory=_tally)
    part: Fraction = field(default_factory=Fraction)


# `--part 1/3`: a fraction written as Fraction reads and writes it.
FRACTION = Convert(str, Fraction, str)


KNOBS = ConfigOptions(
    f"{__name__}:Knobs",
    "count",
    "ratio",
    "label",
    "name",
    Flag("words", convert=SHELL_WORDS),
    Flag("limit", "--max-widgets", ZERO_IS_NONE),
    "loud",
    "where",
    "tags",
    Flag("part", convert=FRACTION),
)


def _app(options: ConfigOptions, seen: list[Any]) -> typer.Typer:
    """A one-command typer app whose command keeps the config it is handed."""
    small = typer.Typer(add_completion=False)

    @small.command()
    @with_configs(knobs=options)
    def make(*, verbose: bool = False, knobs: Knobs) -> None:
        seen.append((verbose, knobs))

    return small


def _params(command: Any) -> dict[str, Any]:
    """The click parameters of a typer command, by their first flag."""
    return {p.opts[0]: p for p in command.params}


def _command(path: list[str]) -> Any:
    command = typer.main.get_command(app)
    for name in path:
        command = command.commands[name]
    return command


def test_the_help_is_the_comment_above_the_field_or_at_its_end() -> None:
    declared = source_fields(f"{__name__}:Knobs")
    assert declared["count"].help == "How many widgets to make, counted twice."
    assert declared["ratio"].help == "A share of the widgets."
    assert declared["label"].help is None
    assert declared["name"].help == "A field without a default is a required option."


def test_each_option_has_its_fields_default_and_comment_and_the_flag_its_name() -> None:
    params = _params(typer.main.get_command(_app(KNOBS, [])))
    defaults = {f.name: f.default for f in dataclasses.fields(Knobs)} | {"words": ["-a", "b c"]}
    assert params["--count"].default == defaults["count"] == 3
    assert params["--ratio"].default == defaults["ratio"]
    assert params["--where"].default == defaults["where"]
    assert params["--words"].default == "-a 'b c'"  # as one shell string
    assert params["--max-widgets"].default == 10
    assert params["--tags"].default == [] and params["--tags"].multiple
    assert params["--part"].default == "0"  # Fraction(), imported from fractions, written by the Convert
    assert params["--name"].required
    assert params["--loud"].secondary_opts == ["--no-loud"]
    assert params["--count"].help == "How many widgets to make, counted twice."
    assert params["--max-widgets"].help == "Widgets at most; None (0 on the command line): no limit."
    assert set(params) == {
        "--verbose",
        "--count",
        "--ratio",
        "--label",
        "--name",
        "--words",
        "--max-widgets",
        "--loud",
        "--where",
        "--tags",
        "--part",
    }


def test_the_command_is_handed_the_config_its_flags_make() -> None:
    seen: list[Any] = []
    small = _app(KNOBS, seen)
    args = ["--name", "n", "--count", "7", "--words", "-x 'y z'", "--max-widgets", "0", "--loud", "--verbose"]
    args += ["--tags", "red", "--tags", "big", "--part", "1/3"]
    result = runner.invoke(small, args)
    assert result.exit_code == 0, result.output
    expected = Knobs(name="n", count=7, words=["-x", "y z"], limit=None, loud=True, tags=["red", "big"])
    assert seen == [(True, dataclasses.replace(expected, part=Fraction(1, 3)))]
    assert runner.invoke(small, ["--name", "n"]).exit_code == 0
    assert seen[-1] == (False, Knobs(name="n"))


def test_a_config_that_refuses_its_values_is_a_bad_parameter() -> None:
    result = runner.invoke(_app(KNOBS, []), ["--name", "n", "--ratio", "2"])
    assert result.exit_code == 2 and "a share is at most 1, not 2.0" in result.output


def test_a_value_its_converter_cannot_read_is_a_bad_parameter() -> None:
    result = runner.invoke(_app(KNOBS, []), ["--name", "n", "--part", "a third"])
    assert result.exit_code == 2 and "Invalid literal for Fraction: 'a third'" in result.output


def test_a_single_fields_option_hands_over_its_value() -> None:
    seen: list[Any] = []
    small = typer.Typer(add_completion=False)

    @small.command()
    @with_configs(count=field_option(f"{__name__}:Knobs", "count"))
    def make(*, count: int) -> None:
        seen.append(count)

    assert runner.invoke(small, ["--count", "9"]).exit_code == 0 and seen == [9]


def test_a_field_no_option_can_be_made_of_is_refused_by_name() -> None:
    with pytest.raises(TypeError, match=r"Computed.third: its default 1 / 3 is not a literal"):
        ConfigOptions(f"{__name__}:Computed", "third")
    with pytest.raises(TypeError, match="Computed.table: dict is not a command-line type"):
        ConfigOptions(f"{__name__}:Computed", "table")
    with pytest.raises(LookupError, match="Knobs.colour: no such field"):
        ConfigOptions(f"{__name__}:Knobs", "colour")
    # A factory the module defines itself would mean running the module to call it.
    with pytest.raises(TypeError, match="Computed.tally: its default_factory _tally is not imported"):
        ConfigOptions(f"{__name__}:Computed", "tally")
    # An imported factory is called, but its value needs a Convert to a command-line form.
    with pytest.raises(TypeError, match="Computed.part: Fraction is not a command-line type"):
        ConfigOptions(f"{__name__}:Computed", "part")


def test_the_shared_data_folder_is_the_one_the_coordinator_makes() -> None:
    """Every command's default --data-dir is read from CoordinatorConfig, where coordinator up's is."""
    from fleet.coordinator.service import CoordinatorConfig

    assert field_default(f"{__name__}:Knobs", "where") == Path("here/there")
    assert DEFAULT_DATA_DIR == CoordinatorConfig().data_dir


def test_a_command_needs_the_parameter_its_options_replace_and_unique_names() -> None:
    def make(*, count: int = 1) -> None: ...

    with pytest.raises(TypeError, match="make has no parameter knobs"):
        with_configs(knobs=KNOBS)(make)
    with pytest.raises(TypeError, match=r"options named twice: \['count'\]"):
        with_configs(count=field_option(f"{__name__}:Knobs", "count"), knobs=KNOBS)(
            lambda *, count, knobs: None
        )


# Every command whose settings are a dataclass: its options derived from it, by parameter.
DERIVED = {
    ("coordinator", "up"): [
        coordinator_cmd.COORDINATOR,
        coordinator_cmd.SCHEDULER,
        coordinator_cmd.RETRAIN,
        coordinator_cmd.CANARY,
    ],
    ("train",): [learn_cmd.MODEL, learn_cmd.TRAINING],
    ("demo",): [demo_cmd.DEMO],
    ("agent",): [agent_cmd.AGENT],
    ("sim", "up"): [sim_cmd.CLOCK_SPEED, sim_cmd.IMAGE_SIZE, sim_cmd.RETRAIN_AFTER],
}


def _field_default(config_class: type, name: str) -> Any:
    declared = {f.name: f for f in dataclasses.fields(config_class)}[name]
    if declared.default_factory is not dataclasses.MISSING:
        return declared.default_factory()
    return declared.default


@pytest.mark.parametrize("path", list(DERIVED), ids=" ".join)
def test_each_derived_option_has_its_fields_default_and_comment(path: tuple[str, ...]) -> None:
    import importlib

    params = {p.name: p for p in _command(list(path)).params}
    for options in DERIVED[path]:
        module, _, class_name = options.source.partition(":")
        config_class = getattr(importlib.import_module(module), class_name)
        for flag in options.flags:
            param = params[flag.param]
            default = _field_default(config_class, flag.field)
            if default is dataclasses.MISSING:
                assert param.required, flag
            else:
                assert param.default == (flag.convert.to_cli(default) if flag.convert else default), flag
            # The field's comment, unless the flag words it for the command line.
            assert param.help and param.help == (
                flag.help or source_fields(options.source)[flag.field].help
            ), flag


# The flags each command had before its options were derived, and must keep.
FLAGS = {
    ("coordinator", "up"): """--data-dir --db --listen --connect --fleet-id --schedule --session-s
        --target-grasps --max-active --min-battery --retrain-after --retrain-every --retrain-min --margin
        --calibrate-after --recalibrate-every --canary --canary-min-grasps --canary-max-grasps
        --credentials --episode-rate --require-consent --shard --roles --train-args --metrics-listen
        --alert-url --verbose""",
    ("train",): """--data-dir --folder --db --out --held-out-home --held-out-share --backbone --patch-size
        --noise --depth --depth-reference --drift --pixel-field --view-channel --parallax-channel
        --floor-patches --camera-fov-deg --spacing --grid --pretrained
        --stage1-epochs --stage2-epochs --batch-size --workers --patch-only --crossfit-folds --crossfit-rounds
        --version
        --baseline --seed
        --turn --colour --device --require-consent""",
    ("demo",): """--robots --homes --trainings --retrain-after --episodes-per-model --train-args
        --depth --max-minutes --seed --data-dir --viewer --live-trials""",
    ("agent",): """--robot-id --connect --driver --driver-options --outbox --fleet-id --collect
        --max-episodes --exit-when-done --grasp-interval --epsilon --policy-seed --correct --credentials
        --metrics-listen --verbose""",
    ("experiment", "noise"): """--episodes-per-robot --trials --newcomer-trials --seed --stage1-epochs
        --stage2-epochs --oracle-k --models --depth --parallax-channel --floor-patches --crossfit-folds
        --out --work-dir --endpoint --workers""",
    ("sim", "up"): """--robots --homes --seed --config --episodes --connect --listen --data-dir --run-dir
        --clock-speed --image-size --retrain-after""",
}


@pytest.mark.parametrize("path", list(FLAGS), ids=" ".join)
def test_the_commands_keep_their_flags(path: tuple[str, ...]) -> None:
    assert {p.opts[0] for p in _command(list(path)).params} == set(FLAGS[path].split())


def test_the_cli_loads_without_torch_or_sqlalchemy() -> None:
    """Why the fields are read from source: every `fleet` command, a robot's agent too, loads them."""
    loaded = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, fleet.cli; print(sorted({'torch', 'sqlalchemy'} & set(sys.modules)))",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    ).stdout
    assert loaded.strip() == "[]"


@pytest.fixture
def quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    """No signal handlers or log handlers left behind by a command run in the test process."""
    for module in (coordinator_cmd, sim_cmd, agent_cmd):
        monkeypatch.setattr(module, "stop_on_signals", threading.Event)
        monkeypatch.setattr(module, "setup_logging", lambda verbose: None)
    monkeypatch.setattr("fleet.cli.common.setup_logging", lambda verbose: None)


def test_coordinator_up_builds_the_scheduler_retrainer_and_canary_from_its_flags(
    monkeypatch: pytest.MonkeyPatch, quiet: None
) -> None:
    seen: list[Any] = []
    monkeypatch.setattr("fleet.coordinator.service.run_coordinator", lambda config, stop: seen.append(config))
    base = ["coordinator", "up", "--metrics-listen", "off"]
    args = ["--schedule", "--target-grasps", "7", "--retrain-after", "0", "--retrain-every", "60"]
    args += ["--calibrate-after", "0", "--train-args", "--stage1-epochs 1", "--canary", "0.5"]
    result = runner.invoke(app, base + args)
    assert result.exit_code == 0, result.output
    from fleet.coordinator.canary import CanaryConfig
    from fleet.coordinator.retraining import RetrainConfig
    from fleet.coordinator.scheduler import SchedulerConfig

    config = seen[-1]
    assert config.scheduler == SchedulerConfig(target_grasps=7)
    assert config.retrain == RetrainConfig(
        after_episodes=None, every_s=60.0, calibrate_after=None, train_args=["--stage1-epochs", "1"]
    )
    assert config.canary == CanaryConfig(share=0.5)
    # Without --schedule no scheduler; with no trigger left (`--retrain-after 0` alone), no retraining.
    assert runner.invoke(app, [*base, "--retrain-after", "0"]).exit_code == 0
    assert seen[-1].scheduler is None and seen[-1].retrain is None
    assert runner.invoke(app, base).exit_code == 0
    assert seen[-1].retrain == RetrainConfig() and seen[-1].canary == CanaryConfig()
    refused = runner.invoke(app, [*base, "--canary", "2"])
    assert refused.exit_code == 2 and "canary share must be between 0 and 1" in refused.output


def test_coordinator_up_builds_its_coordinator_config_from_its_flags(
    monkeypatch: pytest.MonkeyPatch, quiet: None
) -> None:
    seen: list[Any] = []
    monkeypatch.setattr("fleet.coordinator.service.run_coordinator", lambda config, stop: seen.append(config))
    from fleet.coordinator.health_http import DEFAULT_LISTEN
    from fleet.coordinator.retraining import RetrainConfig
    from fleet.coordinator.service import CoordinatorConfig
    from fleet.coordinator.shards import Shard
    from fleet.protocol.session import DEFAULT_ENDPOINT, DEFAULT_TLS_ENDPOINT

    # Without flags: the fields' defaults, but for the retrainer and the metrics port the CLI turns on.
    assert runner.invoke(app, ["coordinator", "up"]).exit_code == 0
    assert seen[-1] == CoordinatorConfig(
        retrain=RetrainConfig(), metrics_listen=DEFAULT_LISTEN, metrics_listen_optional=True
    )
    args = ["--data-dir", "d", "--db", "sqlite:///x.db", "--fleet-id", "f2", "--credentials", "creds"]
    args += ["--episode-rate", "5", "--no-require-consent", "--shard", "1/4", "--roles", "ingest, control"]
    args += ["--alert-url", "json://127.0.0.1:9", "--metrics-listen", "127.0.0.1:19464"]
    result = runner.invoke(app, ["coordinator", "up", *args])
    assert result.exit_code == 0, result.output
    assert seen[-1] == CoordinatorConfig(
        data_dir=Path("d"),
        db_url="sqlite:///x.db",
        fleet_id="f2",
        listen=[DEFAULT_TLS_ENDPOINT],  # with credentials every link is TLS
        retrain=RetrainConfig(),
        credentials=Path("creds"),
        episode_rate=5.0,
        require_consent=False,
        shard=Shard(1, 4),
        roles=frozenset({"ingest", "control"}),
        metrics_listen="127.0.0.1:19464",
        alert_urls=["json://127.0.0.1:9"],
    )
    # Joining routers it embeds none, so the default endpoint stays the plain one it does not open.
    joining = ["--credentials", "c", "--connect", "tls/10.0.0.5:7447", "--connect", "tls/10.0.0.6:7447"]
    assert runner.invoke(app, ["coordinator", "up", *joining]).exit_code == 0
    assert seen[-1].connect == ["tls/10.0.0.5:7447", "tls/10.0.0.6:7447"]
    assert seen[-1].listen == [DEFAULT_ENDPOINT] and seen[-1].listen_endpoints == []
    for shard, why in [("1-4", "shard must be written i/N"), ("4/4", "the index must be in 0..3")]:
        refused = runner.invoke(app, ["coordinator", "up", "--shard", shard])
        assert refused.exit_code == 2 and why in refused.output


def test_train_hands_its_model_and_training_configs_to_the_training(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    seen: list[Any] = []
    monkeypatch.setattr(learn_cmd, "_source", lambda *args: ([], tmp_path))
    monkeypatch.setattr("fleet.training.split_for_training", lambda records, homes, share: ([], []))
    monkeypatch.setattr(
        "fleet.training.train_model",
        lambda train, test, root, out, model, training, **kw: seen.append((model, training)),
    )
    args = ["train", "--grid", "5", "--spacing", "4", "--pretrained", "w.safetensors"]
    args += ["--stage1-epochs", "1", "--no-turn", "--workers", "0", "--batch-size", "16"]
    result = runner.invoke(app, [*args, "--crossfit-folds", "3"])
    assert result.exit_code == 0, result.output
    from learner.config import ModelConfig
    from learner.train import TrainConfig

    assert seen == [
        (
            ModelConfig(grid=5, spacing=4, pretrained_path="w.safetensors"),
            TrainConfig(stage1_epochs=1, turn=False, workers=0, batch_size=16, crossfit_folds=3),
        )
    ]
    refused = runner.invoke(app, [*args, "--crossfit-folds", "1"])
    assert refused.exit_code == 2 and "crossfit_folds must be 0 (off) or at least 2" in refused.output
    # What the coordinator and the demo retrain with unless told otherwise: cross-fitted.
    from fleet.coordinator.retraining import RetrainConfig
    from fleet.demo import DemoConfig

    for defaults in (RetrainConfig().train_args, shlex.split(DemoConfig().train_args)):
        seen.clear()
        assert runner.invoke(app, ["train", *defaults]).exit_code == 0
        assert seen[0][1].crossfit_folds == 6, defaults


def test_demo_runs_on_the_config_its_flags_make(monkeypatch: pytest.MonkeyPatch, quiet: None) -> None:
    seen: list[Any] = []

    class Stop(Exception):
        """Raised where the demo would start: only its config is looked at."""

    def run_demo(config: Any, robots: Any, console: Any) -> None:
        seen.append(config)
        raise Stop

    monkeypatch.setattr("fleet.demo.run_demo", run_demo)
    result = runner.invoke(app, ["demo", "--trainings", "1", "--train-args", "--stage1-epochs 1", "--viewer"])
    assert isinstance(result.exception, Stop), result.output
    from fleet.demo import DemoConfig

    assert seen == [DemoConfig(trainings=1, train_args="--stage1-epochs 1", viewer=True)]


def test_agent_builds_its_config_from_its_flags_and_the_shared_ones(
    monkeypatch: pytest.MonkeyPatch, quiet: None
) -> None:
    seen: list[Any] = []

    class Robot:
        def close(self) -> None: ...

    class Agent:
        def __init__(self, config: Any, robot: Robot) -> None:
            seen.append(config)

        def run(self, stop: threading.Event) -> None: ...

    monkeypatch.setattr("agent.agent.Agent", Agent)
    monkeypatch.setattr("agent.drivers.load_driver", lambda name: lambda robot_id, options: Robot())
    args = ["agent", "--robot-id", "r9", "--grasp-interval", "0.5", "--no-correct", "--max-episodes", "3"]
    args += ["--fleet-id", "f2", "--connect", "tcp/10.0.0.5:7447", "--outbox", "o.db"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    from agent.agent import AgentConfig

    assert seen == [
        AgentConfig(
            robot_id="r9",
            fleet_id="f2",
            connect=["tcp/10.0.0.5:7447"],
            outbox_path=Path("o.db"),
            grasp_interval_s=0.5,
            correct_execution=False,
            max_episodes=3,
        )
    ]


def test_sim_up_passes_its_clock_image_and_retraining_flags_on(
    monkeypatch: pytest.MonkeyPatch, quiet: None, tmp_path: Path
) -> None:
    started: dict[str, Any] = {}

    class LocalFleet:
        def __init__(self, run_dir: Path, endpoint: str) -> None: ...

        def __enter__(self) -> LocalFleet:
            return self

        def __exit__(self, *exc: object) -> None: ...

        def register(self, data_dir: Path, robots: dict[str, str]) -> None: ...

        def start_coordinator(self, data_dir: Path, args: list[str]) -> None:
            started["coordinator"] = args

        def start_agent(self, robot_id: str, driver: str, options: dict, extra: list[str]) -> None:
            started[robot_id] = options

        def exited(self) -> dict[str, int]:
            return {name: 0 for name in started if name != "coordinator"}

    monkeypatch.setattr("fleet.supervisor.LocalFleet", LocalFleet)
    args = ["sim", "up", "--robots", "1", "--homes", "1", "--data-dir", str(tmp_path), "--episodes", "1"]
    args += ["--clock-speed", "30", "--image-size", "64", "--retrain-after", "0"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert started["coordinator"] == ["--retrain-after", "0"]
    assert started["r1"]["clock_speed"] == 30.0 and started["r1"]["image_size"] == 64


def test_a_help_is_shown_as_written_and_a_pragma_is_no_help() -> None:
    from fleet.cli.config_options import _help, _plain

    assert (
        _plain("a share in [0, 1], not [bold]markup[/bold]")
        == r"a share in [0, 1], not \[bold]markup\[/bold]"
    )
    tree = ast.parse("class C:\n    x: int = 1  # noqa: E501\n    y: int = 2  # the y\n")
    comments = {2: ("noqa: E501", False), 3: ("the y", False)}
    x, y = tree.body[0].body
    assert (_help(x, comments), _help(y, comments)) == (None, "the y")


@pytest.mark.parametrize(
    ("experiment", "option", "value", "named"),
    [
        ("paper", "--depth-reference", "flor", "point, floor"),
        ("paper", "--grid", "4", "odd and at least 3, not 4"),
        ("paper", "--noise", "gauss", "noise must be one of ('grid', 'gaussian'), not 'gauss'"),
        ("paper", "--parallax-channel", "--trials=4", "made from the depth image: add --depth"),
        ("paper", "--floor-patches", "--trials=4", "made from the depth image: add --depth"),
        (
            "noise",
            "--floor-patches",
            "--trials=4",
            "--floor-patches is made from the depth image: add --depth",
        ),
        ("noise", "--models", "drift,gausian", "'gausian' (known: paper, 5x5, gaussian, drift, field)"),
        ("paper", "--workers", "-1", "greater than or equal to 0"),
        ("paper", "--crossfit-folds", "1", "crossfit_folds must be 0 (off) or at least 2, not 1"),
        ("paper", "--crossfit-rounds", "2", "above 1 only with crossfit_folds, not 2"),
        ("noise", "--workers", "-1", "a count of processes (0: one per core), not -1"),
        ("noise", "--crossfit-folds", "1", "crossfit_folds must be 0 (off) or at least 2, not 1"),
    ],
)
def test_an_experiment_refuses_an_unknown_choice_before_collecting(
    tmp_path: Path, experiment: str, option: str, value: str, named: str
) -> None:
    work = tmp_path / "work"
    args = ["experiment", experiment, option, value, "--work-dir", str(work), "--out", str(tmp_path)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and named in re.sub(r"[│\s]+", " ", result.output), result.output
    assert not work.exists()
