"""Plugin discovery: in-process registries, and real distributions found by entry point."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bop_core.data.annotation import Label, SkillVocabulary
from bop_core.data.demonstration import SkillClip
from bop_core.errors import PluginError
from bop_core.hookspecs import Backend, hookimpl
from bop_core.plugins import (
    CORE_DISTRIBUTION,
    BackendRegistry,
    get_plugin_manager,
    list_backends,
    normalize_kind,
    plugin_errors,
)
from bop_core.protocols import Annotator, Planner

FIXTURES = Path(__file__).parent / "fixtures"


class EchoPlanner:
    """A planner that returns the empty plan (enough to satisfy the protocol)."""

    def __init__(self, name: str = "echo") -> None:
        self.name = name

    def plan(self, domain, problem, time_limit_s=None):
        from bop_core.planning.model import Plan

        return Plan(planner=self.name)


class Nameless:
    def plan(self, domain, problem, time_limit_s=None):
        return None


class GoodPlugin:
    @hookimpl
    def planners(self) -> list[Backend]:
        return [Backend("planner", "echo", EchoPlanner, "returns empty plans"),
                Backend("planner", "nameless", Nameless, "lacks the name attribute")]


class NotAListPlugin:
    @hookimpl
    def planners(self):
        return Backend("planner", "single", EchoPlanner)


class DuplicatePlugin:
    @hookimpl
    def planners(self) -> list[Backend]:
        return [Backend("planner", "echo", EchoPlanner, "a second 'echo'"),
                Backend("planner", "echo-2", EchoPlanner)]


class UnresolvablePlugin:
    @hookimpl
    def annotators(self) -> list[Backend]:
        return [Backend("annotator", "ghost", "no_such_package_xyz.annotator:Ghost"),
                Backend("annotator", "missing-attr", "bop_core.geometry:NoSuchAnnotator"),
                Backend("planner", "wrong-hook", EchoPlanner)]


class TypoPlugin:
    @hookimpl
    def planner(self) -> list[Backend]:  # not a hook: the hook is "planners"
        return []


class RaisingPlugin:
    @hookimpl
    def skill_policies(self) -> list[Backend]:
        raise RuntimeError("policy registry exploded")


@pytest.fixture()
def registry() -> BackendRegistry:
    reg = BackendRegistry()
    for name, plugin in [("good", GoodPlugin()), ("not-a-list", NotAListPlugin()),
                         ("duplicate", DuplicatePlugin()), ("unresolvable", UnresolvablePlugin()),
                         ("typo", TypoPlugin()), ("raising", RaisingPlugin())]:
        assert reg.register(plugin, name=name, distribution=f"dist-{name}")
    return reg


def test_bad_registrations_are_reported_and_do_not_hide_good_ones(registry) -> None:
    names = {(b.kind, b.name): b.distribution for b in registry.backends()}
    assert names == {("planner", "echo"): "dist-good", ("planner", "nameless"): "dist-good",
                     ("planner", "echo-2"): "dist-duplicate"}
    problems = {(f.distribution, f.backend): f.message for f in registry.failures()}
    assert "must return a list of Backend" in problems[("dist-not-a-list", "")]
    assert "already taken by distribution 'dist-good'" in problems[("dist-duplicate",
                                                                     "planner/echo")]
    assert "no module named 'no_such_package_xyz" in problems[("dist-unresolvable",
                                                               "annotator/ghost")]
    assert "defines no 'NoSuchAnnotator'" in problems[("dist-unresolvable",
                                                       "annotator/missing-attr")]
    assert "has kind 'planner'" in problems[("dist-unresolvable", "planner/wrong-hook")]
    assert "unknown hook 'planner'" in problems[("dist-typo", "")]
    assert "policy registry exploded" in problems[("dist-raising", "")]
    assert len(registry.failures()) == 7


def test_load_instantiates_and_checks_the_protocol(registry) -> None:
    planner = registry.load("planners", "echo", name="custom")
    assert isinstance(planner, Planner) and planner.name == "custom"
    with pytest.raises(PluginError, match=r"missing \['name'\]"):
        registry.load("planner", "nameless")
    with pytest.raises(PluginError, match=r"arguments \['depth'\] do not fit"):
        registry.load("planner", "echo", depth=3)
    with pytest.raises(PluginError, match=r"no planner backend named 'lama'; available: "
                                          r"\['echo', 'nameless', 'echo-2'\]"):
        registry.load("planner", "lama")
    with pytest.raises(PluginError, match="it was rejected"):
        registry.load("annotator", "ghost")


def test_kinds_are_normalised() -> None:
    assert normalize_kind("abstraction-solvers") == "abstraction_solver"
    assert normalize_kind("Planner") == "planner"
    with pytest.raises(PluginError, match="unknown backend kind 'robot'"):
        normalize_kind("robot")


def test_same_plugin_object_twice_is_reported() -> None:
    reg = BackendRegistry()
    plugin = GoodPlugin()
    assert reg.register(plugin, name="first", distribution="d1")
    assert not reg.register(plugin, name="second", distribution="d2")
    assert [f.distribution for f in reg.failures()] == ["d2"]


def test_builtins_go_through_the_same_hooks() -> None:
    manager = get_plugin_manager()
    builtin = manager.get_plugin("bop_core.builtins")
    assert builtin is not None
    for hook in ("abstraction_solvers", "planners", "annotators"):
        assert builtin in [impl.plugin for impl in getattr(manager.hook, hook).get_hookimpls()]
    # Each built-in is either usable or reported (its module may not be installed yet).
    listed = {(b.kind, b.name) for b in list_backends() if b.distribution == CORE_DISTRIBUTION}
    reported = {tuple(f.backend.split("/")) for f in plugin_errors()
                if f.distribution == CORE_DISTRIBUTION}
    for key in [("abstraction_solver", "asp"), ("planner", "fast-downward"),
                ("annotator", "reference")]:
        assert key in listed | reported


@pytest.fixture(scope="module")
def installed_plugins(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Install the two fixture distributions with pip into a throw-away --target dir."""
    work = tmp_path_factory.mktemp("plugins")
    sources = [shutil.copytree(FIXTURES / name, work / name)
               for name in ("bop_plugin_example", "bop_plugin_broken")]
    target = work / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet",
                    "--disable-pip-version-check", "--no-deps", "--no-build-isolation",
                    "--no-index", "--target", str(target), *map(str, sources)],
                   check=True, capture_output=True, timeout=120)
    return target


def run_with(target: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(target), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return subprocess.run(list(args), env=env, capture_output=True, text=True, timeout=60)


def bop_command() -> list[str]:
    script = Path(sys.executable).with_name("bop")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from bop_core.cli import main; sys.exit(main())"]


def test_installed_plugin_is_discovered_and_broken_one_reported(installed_plugins: Path) -> None:
    result = run_with(installed_plugins, *bop_command(), "plugins", "--json")
    assert result.returncode == 0, result.stderr
    payload = json.loads(result.stdout)
    backends = {(b["kind"], b["name"]): b for b in payload["backends"]}
    example = backends[("annotator", "example-annotator")]
    assert example["distribution"] == "bop-plugin-example"
    assert example["plugin"] == "example"
    assert backends[("perception", "example-fixed-scene")]["distribution"] == "bop-plugin-example"
    broken = [e for e in payload["errors"] if e["distribution"] == "bop-plugin-broken"]
    assert len(broken) == 1
    assert broken[0]["entry_point"] == "broken"
    assert "sensor driver is not installed" in broken[0]["message"]

    table = run_with(installed_plugins, *bop_command(), "plugins")
    assert table.returncode == 0, table.stderr
    assert "example-annotator" in table.stdout and "bop-plugin-broken" in table.stdout


def test_installed_plugin_backend_is_loadable(installed_plugins: Path) -> None:
    script = (
        "import json\n"
        "from bop_core.plugins import load_backend\n"
        "from bop_core.data.annotation import SkillVocabulary\n"
        "from bop_core.data.demonstration import SkillClip\n"
        "a = load_backend('annotator', 'example-annotator', pixel_tolerance=2.0)\n"
        "v = SkillVocabulary(skills=['load_pallet', 'unload_pallet', 'drive'])\n"
        "c = SkillClip(demonstration_id='x', trajectory_summary='drive forward then load')\n"
        "p = load_backend('perception', 'example-fixed-scene').observe()\n"
        "print(json.dumps([a.name, a.pixel_tolerance, a.classify_skill(c, v).name,"
        " [e.track_id for e in p]]))\n")
    result = run_with(installed_plugins, sys.executable, "-c", script)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == ["example-keyword", 2.0, "load_pallet", ["cube_0"]]


def test_example_annotator_satisfies_the_protocol() -> None:
    # The fixture source itself (not installed): a real Annotator implementation.
    sys.path.insert(0, str(FIXTURES / "bop_plugin_example"))
    try:
        from bop_plugin_example.annotator import KeywordAnnotator
    finally:
        sys.path.remove(str(FIXTURES / "bop_plugin_example"))
    annotator = KeywordAnnotator()
    assert isinstance(annotator, Annotator)
    label = annotator.classify_skill(
        SkillClip(demonstration_id="d", frames=[np.zeros((2, 2, 3), np.uint8)],
                  trajectory_summary="unload the pallet"),
        SkillVocabulary(skills=["load_pallet", "unload_pallet"]))
    assert label == Label(name="unload_pallet", confidence=1.0)
