"""Counterexample-guided search of one tier: action schemas first, valuations second.

The joint program of a tier (``encodings/strips.lp`` over every learning graph) guesses
the lifted model, the objects and every node's valuation at once; for hanoi1op_3x2's
arity-3 tiers clasp needs 20 to 60 s to a first model, although the right schema, once
fixed, gets its valuations in 0.04 s. :class:`CegarProgram` splits the two:

- the *proposer* is the same encoding over a small sub-graph of the leading learning
  graph (the ball of ``radius`` around node 0, boundary nodes keeping their out-degrees,
  see ``solver.ball_subgraph``). It is a relaxation of the whole problem: every
  model of the learning graphs restricts to one of the ball. Its models are candidate
  schemas (predicates, arities, preconditions, effects, inequalities, and the leading
  graph's object count).
- the *checker* is the tier's full program (the learning graphs, as in the joint search),
  solved under the candidate's schema atoms as assumptions: what is left to search is
  the valuations, which is fast. A model of the checker is a model of the tier. When it
  is unsatisfiable, clasp's unsatisfiable core names a subset of the assumed schema
  literals that no valuation completes; that subset enters the proposer as a nogood
  (sound: any schema agreeing with it fails the checker), so one refutation excludes
  every schema that shares the core (hanoi1op_3x2, 5 objects, 3 predicates, arity 3: a
  core has about 25 of the 114 schema literals; the tier takes about 40 refutations).

The solver also uses it the other way round, once a larger graph has refuted a model
(``ASPAbstractionSolver._checking_program``): the proposer is then the tier's joint
program over the learning graphs and the checker adds all of the refuting graph, so a
model of the checker also explains that graph (hanoi1op: 1 to 3 refutations, each check
on hanoi1op_3x3 taking 1 to 37 s). The checker is grounded when the first proposal comes.

An unsatisfiable proposer refutes the tier (it is a relaxation, and the nogoods are
implied); an empty core means the checker is unsatisfiable whatever the schema. Calls
are resumable like :class:`~bop_core.abstraction.clingo_call.GroundedProgram`: both
controls, the learnt nogoods and a candidate whose check ran out of time are kept.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import clingo

from bop_core.abstraction.asp_program import decode_model, encoding_path
from bop_core.abstraction.clingo_call import CallOutcome

#: the atoms of a model that make up its schema (and the leading graph's object count)
SCHEMA_ATOMS = frozenset({"pred", "parity", "aarity", "neq", "pre", "add", "del", "obj"})


def _schema_symbol(symbol: clingo.Symbol, instance: int) -> bool:
    if symbol.name not in SCHEMA_ATOMS:
        return False
    # objects of the leading graph only: further learning graphs choose their own count
    return symbol.name != "obj" or symbol.arguments[0].number == instance


class CegarProgram:
    """A tier searched by proposing schemas on a sub-graph and checking them on the whole
    learning set (see the module docstring). ``proposer_programs``: the tier's bounds
    and the sub-graph's facts (as instance 1); ``checker_programs``: the tier's facts for
    every learning graph (the joint program's). Same ``solve`` interface as
    :class:`~bop_core.abstraction.clingo_call.GroundedProgram`."""

    def __init__(self, proposer_programs: list[str], checker_programs: list[str],
                 threads: int = 1):
        start = time.perf_counter()
        parallel = [f"--parallel-mode={threads}"] if threads > 1 else []
        self.proposer = clingo.Control(["--opt-mode=ignore"] + parallel)
        self.proposer.load(encoding_path("strips.lp"))
        self.proposer.add("base", [], "\n".join(proposer_programs))
        self.proposer.ground([("base", [])])
        self.ground_s = time.perf_counter() - start
        # the checker is grounded when the first proposal comes (a tier the proposer
        # refutes, or that runs out of time first, never pays for it)
        self._options = ["--opt-mode=ignore"] + parallel
        self._checker_programs = checker_programs
        self._checker: _Checker | None = None
        self._pending: frozenset[clingo.Symbol] | None = None  # proposal not yet checked
        self._cuts = 0
        self.refutations = 0  # proposals the checker refuted, over all calls
        self.solved_s = 0.0

    # ------------------------------------------------------------------ one call
    def solve(self, labels: Sequence[str], call_time_s: float, optimize_time_s: float,
              domain_name: str, total_s: float | None = None) -> CallOutcome:
        """Propose and check until a model, a refutation of the tier or ``call_time_s``
        (``optimize_time_s`` is not used: the first model is returned; ``total_s``
        caps the call as well)."""
        t0 = time.perf_counter()
        limit = call_time_s if total_s is None else min(call_time_s, total_s)
        deadline = t0 + limit
        outcome = CallOutcome(status="unknown")  # ground_s is set at the end
        while True:
            if self._pending is None:
                proposal, status = self._propose(deadline)
                if status != "sat":
                    outcome.status = status
                    break
                self._pending = proposal
            status, symbols, core = self._check(self._pending, deadline)
            if status == "unknown":
                break
            if status == "sat":
                outcome.status = "sat"
                outcome.model = decode_model(symbols, labels, domain_name)
                outcome.model.cost = []
                outcome.first_model_s = outcome.best_model_s = time.perf_counter() - t0
                self._pending = None
                break
            if not core:
                outcome.status = "unsat"  # no schema completes: the tier is refuted
                break
            self._exclude(self._pending, core)
            self._pending = None
        outcome.seconds = time.perf_counter() - t0
        outcome.ground_s = self.ground_s
        self.solved_s += outcome.seconds
        return outcome

    # ------------------------------------------------------------------ the two solvers
    @staticmethod
    def _timed_solve(control: clingo.Control, deadline: float, **kwargs):
        """One solve that stops at ``deadline``: (result or None on timeout, last model's
        symbols, the core of an unsatisfiable solve under assumptions)."""
        remaining = deadline - time.perf_counter()
        if remaining <= 0:
            return None, None, []
        found: list = []

        def on_model(model: clingo.Model) -> None:
            found[:] = [model.symbols(atoms=True)]

        with control.solve(on_model=on_model, async_=True, **kwargs) as handle:
            if not handle.wait(remaining):
                handle.cancel()
                handle.get()
                return None, None, []
            result = handle.get()
            core = list(handle.core()) if result.unsatisfiable and "assumptions" in kwargs \
                else []
        return result, (found[0] if found else None), core

    def _propose(self, deadline: float) -> tuple[frozenset | None, str]:
        result, symbols, _ = self._timed_solve(self.proposer, deadline)
        if result is None:
            return None, "unknown"
        if not result.satisfiable:
            return None, "unsat"
        return frozenset(s for s in symbols if _schema_symbol(s, 1)), "sat"

    def _check(self, proposal: frozenset, deadline: float):
        """("sat", the checker's model, []), ("unsat", None, its core over the schema
        literals) or ("unknown", None, []) when ``deadline`` comes first."""
        if self._checker is None:
            start = time.perf_counter()
            self._checker = _Checker(self._checker_programs, self._options)
            self.ground_s += time.perf_counter() - start
        checker = self._checker
        assumptions = [(x, x in proposal) for x in checker.schema]
        result, symbols, core = self._timed_solve(checker.control, deadline,
                                                  assumptions=assumptions)
        if result is None:
            return "unknown", None, []
        if result.satisfiable:
            return "sat", [x for x in symbols if x.name in _SHOWN], []
        return "unsat", None, [checker.literal[abs(lit)] for lit in core
                               if abs(lit) in checker.literal]

    def _exclude(self, proposal: frozenset, core: Sequence[clingo.Symbol]) -> None:
        """Add the nogood of a refuted proposal's core to the proposer."""
        body = ", ".join(str(s) if s in proposal else f"not {s}"
                         for s in sorted(set(core)))
        self._cuts += 1
        self.refutations += 1
        part = f"cegar_cut{self._cuts}"
        self.proposer.add(part, [], f":- {body}.")
        self.proposer.ground([(part, [])])


#: the atoms ``decode_model`` reads (the encoding's #show list)
_SHOWN = frozenset({"obj", "pred", "parity", "aarity", "neq", "pre", "add", "del", "val",
                    "static", "unobserved", "emap", "qtype", "ptype"})


class _Checker:
    """One grounded checker of :class:`CegarProgram`: the control and its schema atoms
    (a proposal assumes each true or false), with their solver literals."""

    def __init__(self, programs: list[str], options: list[str]):
        self.control = clingo.Control(options)
        self.control.load(encoding_path("strips.lp"))
        self.control.add("base", [], "\n".join(programs))
        self.control.ground([("base", [])])
        atoms = [a for a in self.control.symbolic_atoms if _schema_symbol(a.symbol, 1)]
        self.schema = [a.symbol for a in atoms]
        self.literal = {a.literal: a.symbol for a in atoms}
