"""Finding, listing and instantiating backends through pluggy and entry points.

The default registry registers the core's own backends (:mod:`bop_core.builtins`) first,
then every plugin declared in the entry-point group ``bop``, one entry point at a time:
a plugin that fails to import, implements an unknown hook or returns a bad
:class:`~bop_core.hookspecs.Backend` is recorded as a :class:`PluginFailure` (with its
distribution and entry-point name) and the others still load. Built-ins go through the
same hooks as any plugin; nothing is special-cased in lookup.

Public API: :func:`get_plugin_manager`, :func:`list_backends`, :func:`load_backend`,
:func:`plugin_errors`, and :class:`BackendRegistry` for a registry of one's own.
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.metadata
import importlib.util
import inspect
from collections.abc import Iterable
from typing import Any, NamedTuple

import pluggy
from pydantic import BaseModel, ValidationError

from bop_core.errors import PluginError
from bop_core.hookspecs import (
    ENTRY_POINT_GROUP,
    HOOK_BY_KIND,
    KIND_BY_HOOK,
    PROJECT_NAME,
    Backend,
    BackendHooks,
    hookimpl,
)

__all__ = [
    "Backend",
    "BackendInfo",
    "BackendRegistry",
    "CORE_DISTRIBUTION",
    "PluginFailure",
    "get_plugin_manager",
    "hookimpl",
    "list_backends",
    "load_backend",
    "normalize_kind",
    "plugin_errors",
]

#: The distribution that ships the core and its built-in backends.
CORE_DISTRIBUTION = "build-on-priors"
#: Plugin name the built-ins are registered under.
BUILTINS_PLUGIN_NAME = "bop_core.builtins"


class BackendInfo(BaseModel):
    """One installed backend as listed by ``bop plugins``.

    ``plugin`` is the name the providing plugin is registered under (its entry-point
    name), ``factory`` the factory as ``module:attribute`` text.
    """

    kind: str
    name: str
    distribution: str
    description: str = ""
    plugin: str = ""
    factory: str = ""


class PluginFailure(BaseModel):
    """A plugin (or one of its backends) that could not be used, and why.

    ``entry_point`` is the entry-point name (the registered plugin name), ``target`` its
    ``module:attribute`` value, ``backend`` the ``kind/name`` concerned when the problem
    is one backend rather than the whole plugin.
    """

    distribution: str
    entry_point: str
    target: str = ""
    backend: str = ""
    message: str

    def __str__(self) -> str:
        where = f"distribution {self.distribution!r}, entry point {self.entry_point!r}"
        if self.target:
            where += f" = {self.target!r}"
        if self.backend:
            where += f", backend {self.backend}"
        return f"{where}: {self.message}"


def normalize_kind(kind: str) -> str:
    """The canonical kind for ``kind``; accepts the hook name and dashes too.

    ``"planners"``, ``"planner"`` -> ``"planner"``; ``"abstraction-solver"`` ->
    ``"abstraction_solver"``. Raises :class:`PluginError` for an unknown kind.
    """
    key = kind.strip().lower().replace("-", "_")
    if key in HOOK_BY_KIND:
        return key
    if key in KIND_BY_HOOK:
        return KIND_BY_HOOK[key]
    raise PluginError(f"unknown backend kind {kind!r}; kinds are {sorted(HOOK_BY_KIND)}")


def _top_level_names(tree: ast.Module) -> tuple[set[str], bool]:
    """Names a module binds at top level (descending into if/try), and whether it is open
    (a star import or a module ``__getattr__`` can provide any name)."""
    names: set[str] = set()
    is_open = False
    pending: list[ast.stmt] = list(tree.body)
    while pending:
        node = pending.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
            is_open = is_open or node.name == "__getattr__"
        elif isinstance(node, ast.Assign | ast.AnnAssign | ast.AugAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                names.update(n.id for n in ast.walk(target) if isinstance(n, ast.Name))
        elif isinstance(node, ast.Import | ast.ImportFrom):
            for alias in node.names:
                if alias.name == "*":
                    is_open = True
                else:
                    names.add(alias.asname or alias.name.split(".")[0])
        elif isinstance(node, ast.If | ast.Try | ast.With):
            pending.extend(node.body)
            pending.extend(getattr(node, "orelse", []))
            pending.extend(getattr(node, "finalbody", []))
            for handler in getattr(node, "handlers", []):
                pending.extend(handler.body)
    return names, is_open


def factory_problem(target: str) -> str | None:
    """Why the lazy factory ``"module:attribute"`` cannot be resolved, or None if it can.

    Checks without executing the module itself: the module must be findable and, when
    its source is available, bind ``attribute`` at top level. (Parent packages are
    imported by the lookup, as for any import.)
    """
    module_name, _, attr_path = target.partition(":")
    try:
        spec = importlib.util.find_spec(module_name)
    except ModuleNotFoundError as exc:
        return f"factory {target!r}: no module named {exc.name or module_name!r}"
    except (ImportError, ValueError) as exc:
        return f"factory {target!r}: module {module_name!r} cannot be found ({exc})"
    except Exception as exc:  # a parent package failed while importing
        return f"factory {target!r}: importing a parent of {module_name!r} failed: " \
               f"{type(exc).__name__}: {exc}"
    if spec is None:
        return f"factory {target!r}: no module named {module_name!r}"
    origin = spec.origin
    if not origin or not origin.endswith(".py"):
        return None  # extension or namespace module: only an import can tell
    try:
        with open(origin, encoding="utf-8") as handle:
            tree = ast.parse(handle.read(), filename=origin)
    except (OSError, SyntaxError, UnicodeDecodeError) as exc:
        return f"factory {target!r}: cannot read module source {origin}: {exc}"
    names, is_open = _top_level_names(tree)
    first = attr_path.split(".")[0]
    if not is_open and first not in names:
        return f"factory {target!r}: module {module_name!r} ({origin}) defines no {first!r}"
    return None


def resolve_factory(target: str) -> Any:
    """Import ``"module:attribute"`` (attribute may be dotted) and return the attribute.

    Raises :class:`PluginError` naming the target when the import or lookup fails.
    """
    module_name, _, attr_path = target.partition(":")
    try:
        value: Any = importlib.import_module(module_name)
    except Exception as exc:
        raise PluginError(f"cannot import {module_name!r} for factory {target!r}: "
                          f"{type(exc).__name__}: {exc}") from exc
    for part in attr_path.split("."):
        try:
            value = getattr(value, part)
        except AttributeError:
            raise PluginError(f"factory {target!r}: {module_name!r} has no attribute "
                              f"{attr_path!r}") from None
    return value


def _distribution_name(dist: importlib.metadata.Distribution | None) -> str:
    if dist is None:
        return "<unknown distribution>"
    return dist.metadata["Name"] or "<unnamed distribution>"


class _Registered(NamedTuple):
    """A valid backend and where it came from."""

    backend: Backend
    info: BackendInfo


class BackendRegistry:
    """A pluggy manager for project ``bop`` plus the collected, validated backends.

    ``register`` adds one plugin; ``load_entry_points`` adds every plugin of an
    entry-point group. Backends are collected (each hook implementation called once,
    separately) on first use and again after any registration.
    """

    def __init__(self) -> None:
        self.manager = pluggy.PluginManager(PROJECT_NAME)
        self.manager.add_hookspecs(BackendHooks)
        self._origin: dict[str, tuple[str, str]] = {}  # plugin name -> (distribution, target)
        self._failures: list[PluginFailure] = []
        self._collected: dict[tuple[str, str], _Registered] | None = None
        self._collect_failures: list[PluginFailure] = []

    # --- registration -------------------------------------------------------------------
    def register(self, plugin: object, name: str, distribution: str, target: str = "") -> bool:
        """Register ``plugin`` under ``name``; False (and a recorded failure) if rejected."""
        try:
            self.manager.register(plugin, name=name)
        except Exception as exc:
            self._record(distribution, name, target, f"rejected by the plugin manager: {exc}")
            return False
        self._origin[name] = (distribution, target)
        self._check_unknown_hooks(plugin, name)
        self._collected = None
        return True

    def load_entry_points(self, group: str = ENTRY_POINT_GROUP) -> None:
        """Load every plugin of entry-point ``group``, one entry point at a time.

        Uses pluggy's ``load_setuptools_entrypoints(group, name=...)`` per entry-point
        name, so one failing import does not stop the others. A name declared by two
        different distributions is loaded once and the clash recorded.
        """
        by_name: dict[str, list[importlib.metadata.EntryPoint]] = {}
        seen: set[tuple[str, str, str]] = set()
        for ep in importlib.metadata.entry_points(group=group):
            key = (ep.name, _distribution_name(ep.dist).lower(), ep.value)
            if key in seen:  # the same distribution visible twice on sys.path
                continue
            seen.add(key)
            by_name.setdefault(ep.name, []).append(ep)
        for ep_name in sorted(by_name):
            first, *others = by_name[ep_name]
            distribution = _distribution_name(first.dist)
            for other in others:
                self._record(_distribution_name(other.dist), ep_name, other.value,
                             f"entry-point name {ep_name!r} is also declared by distribution "
                             f"{distribution!r}; only one of them is loaded: rename one")
            if self.manager.has_plugin(ep_name):
                self._record(distribution, ep_name, first.value,
                             f"a plugin named {ep_name!r} is already registered; rename the "
                             f"entry point")
                continue
            known = {id(p) for p, _ in self.manager.list_plugin_distinfo()}
            try:
                self.manager.load_setuptools_entrypoints(group, name=ep_name)
            except Exception as exc:
                self._record(distribution, ep_name, first.value,
                             f"failed to load: {type(exc).__name__}: {exc}")
                continue
            for plugin, dist in self.manager.list_plugin_distinfo():
                if id(plugin) in known:
                    continue
                name = self.manager.get_name(plugin)
                if name is not None:
                    self._origin[name] = (dist.project_name, first.value)
                    self._check_unknown_hooks(plugin, name)
        self._collected = None

    def _check_unknown_hooks(self, plugin: object, name: str) -> None:
        distribution, target = self._origin[name]
        for caller in self.manager.get_hookcallers(plugin) or []:
            if not caller.has_spec():
                self._record(distribution, name, target,
                             f"implements unknown hook {caller.name!r}; hooks are "
                             f"{sorted(KIND_BY_HOOK)}")

    def _record(self, distribution: str, entry_point: str, target: str, message: str,
                backend: str = "", during_collect: bool = False) -> None:
        failure = PluginFailure(distribution=distribution, entry_point=entry_point,
                                target=target, backend=backend, message=message)
        (self._collect_failures if during_collect else self._failures).append(failure)

    # --- collection ---------------------------------------------------------------------
    def _collect(self) -> dict[tuple[str, str], _Registered]:
        if self._collected is not None:
            return self._collected
        self._collect_failures = []
        collected: dict[tuple[str, str], _Registered] = {}
        for kind, hook_name in HOOK_BY_KIND.items():
            caller = getattr(self.manager.hook, hook_name)
            for impl in caller.get_hookimpls():
                distribution, target = self._origin.get(impl.plugin_name,
                                                        ("<unknown distribution>", ""))
                for backend in self._call_hook(impl, hook_name, distribution, target):
                    label = f"{backend.kind}/{backend.name}"
                    problem = None
                    if backend.kind != kind:
                        problem = f"returned by hook {hook_name!r} but has kind {backend.kind!r}"
                    elif (kind, backend.name) in collected:
                        first = collected[(kind, backend.name)].info
                        problem = (f"name {backend.name!r} is already taken by distribution "
                                   f"{first.distribution!r} (entry point {first.plugin!r}); "
                                   f"this one is ignored: rename it")
                    elif isinstance(backend.factory, str):
                        problem = factory_problem(backend.factory)
                    if problem is not None:
                        self._record(distribution, impl.plugin_name, target, problem,
                                     backend=label, during_collect=True)
                        continue
                    info = BackendInfo(kind=kind, name=backend.name, distribution=distribution,
                                       description=backend.description,
                                       plugin=impl.plugin_name, factory=backend.factory_text)
                    collected[(kind, backend.name)] = _Registered(backend=backend, info=info)
        self._collected = collected
        return collected

    def _call_hook(self, impl: pluggy.HookImpl, hook_name: str, distribution: str,
                   target: str) -> list[Backend]:
        """Call one hook implementation alone; a failure hides only this implementation."""
        try:
            result = impl.function()
        except Exception as exc:
            message = f"hook {hook_name!r} raised {type(exc).__name__}: {exc}"
            if isinstance(exc, ValidationError):
                message = f"hook {hook_name!r} built an invalid Backend: {exc}"
            self._record(distribution, impl.plugin_name, target, message, during_collect=True)
            return []
        if not isinstance(result, list | tuple):
            self._record(distribution, impl.plugin_name, target,
                         f"hook {hook_name!r} must return a list of Backend, got "
                         f"{type(result).__name__}", during_collect=True)
            return []
        good = []
        for index, item in enumerate(result):
            if isinstance(item, Backend):
                good.append(item)
            else:
                self._record(distribution, impl.plugin_name, target,
                             f"hook {hook_name!r} item {index} is a {type(item).__name__}, "
                             f"not a Backend", during_collect=True)
        return good

    # --- queries ------------------------------------------------------------------------
    def backends(self, kind: str | None = None) -> list[BackendInfo]:
        """Valid backends (all kinds, or one), in kind order then registration order."""
        wanted = normalize_kind(kind) if kind is not None else None
        return [r.info for (k, _), r in self._collect().items() if wanted in (None, k)]

    def failures(self) -> list[PluginFailure]:
        """Every plugin or backend that could not be used, in the order found."""
        self._collect()
        return [*self._failures, *self._collect_failures]

    def backend(self, kind: str, name: str) -> tuple[Backend, BackendInfo]:
        """The registered backend ``kind``/``name``; :class:`PluginError` lists the names."""
        canonical = normalize_kind(kind)
        found = self._collect().get((canonical, name))
        if found is None:
            names = [n for (k, n) in self._collect() if k == canonical]
            hint = ""
            failed = [f for f in self.failures() if f.backend == f"{canonical}/{name}"]
            if failed:
                hint = f"; it was rejected: {failed[0]}"
            raise PluginError(f"no {canonical} backend named {name!r}; available: "
                              f"{names or 'none'} (see `bop plugins`){hint}")
        return found.backend, found.info

    def load(self, kind: str, name: str, /, **kwargs: Any) -> Any:
        """Instantiate backend ``kind``/``name`` with ``kwargs`` and check its protocol.

        ``kind`` and ``name`` are positional-only, so ``kwargs`` may hold a ``name`` of
        its own for the factory.

        Raises :class:`PluginError` when the name is unknown, the factory cannot be
        imported, ``kwargs`` do not fit the factory's signature, or the instance lacks
        members of the kind's protocol (:data:`bop_core.protocols.PROTOCOL_BY_KIND`).
        Errors raised by the factory itself propagate unchanged.
        """
        from bop_core.protocols import PROTOCOL_BY_KIND, missing_members

        backend, info = self.backend(kind, name)
        where = f"{info.kind} backend {info.name!r} from distribution {info.distribution!r}"
        factory = backend.factory
        if isinstance(factory, str):
            try:
                factory = resolve_factory(factory)
            except PluginError as exc:
                raise PluginError(f"{where}: {exc}") from exc
        if not callable(factory):
            raise PluginError(f"{where}: factory {info.factory!r} is a "
                              f"{type(factory).__name__}, not callable")
        try:
            signature = inspect.signature(factory)
        except (TypeError, ValueError):
            signature = None
        if signature is not None:
            try:
                signature.bind(**kwargs)
            except TypeError as exc:
                raise PluginError(f"{where}: arguments {sorted(kwargs)} do not fit "
                                  f"{info.factory}{signature}: {exc}") from None
        instance = factory(**kwargs)
        missing = missing_members(instance, PROTOCOL_BY_KIND[info.kind])
        if missing:
            raise PluginError(f"{where}: {type(instance).__name__} does not implement "
                              f"{PROTOCOL_BY_KIND[info.kind].__name__}; missing {missing}")
        return instance


def _builtin_registry(load_entry_points: bool = True) -> BackendRegistry:
    from bop_core import builtins

    registry = BackendRegistry()
    registry.register(builtins, name=BUILTINS_PLUGIN_NAME, distribution=CORE_DISTRIBUTION,
                      target=BUILTINS_PLUGIN_NAME)
    if load_entry_points:
        registry.load_entry_points(ENTRY_POINT_GROUP)
    return registry


@functools.cache
def default_registry() -> BackendRegistry:
    """The process-wide registry: built-ins plus entry-point group ``bop`` (cached)."""
    return _builtin_registry()


def get_plugin_manager() -> pluggy.PluginManager:
    """The process-wide pluggy manager (cached; see :func:`default_registry`)."""
    return default_registry().manager


def list_backends(kind: str | None = None) -> list[BackendInfo]:
    """Every valid installed backend, or those of one ``kind``."""
    return default_registry().backends(kind)


def load_backend(kind: str, name: str, /, **kwargs: Any) -> Any:
    """Instantiate the installed backend ``kind``/``name`` with ``kwargs``.

    ``kind`` and ``name`` are positional-only; see :meth:`BackendRegistry.load` for the
    checks and the :class:`PluginError` cases.
    """
    return default_registry().load(kind, name, **kwargs)


def plugin_errors() -> list[PluginFailure]:
    """Every plugin load or registration problem found by the default registry."""
    return default_registry().failures()


def backends_by_kind(infos: Iterable[BackendInfo]) -> dict[str, list[BackendInfo]]:
    """Group listings by kind, in :data:`~bop_core.hookspecs.HOOK_BY_KIND` order."""
    grouped: dict[str, list[BackendInfo]] = {kind: [] for kind in HOOK_BY_KIND}
    for info in infos:
        grouped[info.kind].append(info)
    return grouped
