% Learning a first-order STRIPS model from labelled state-transition graphs.
% After Bonet & Geffner (ECAI 2020) and Rodriguez, Bonet, Romero & Geffner (KR 2021);
% this encoding is our own. A model is:
%   predicates p(P) with arity 0..2, one lifted action per label with arity 0..3,
%   positive preconditions, add and delete effects over the action's parameters,
%   parameter inequalities, a set of objects per graph and a valuation of every node,
% such that every edge N -L-> M is a grounding of L applicable in N whose successor
% is exactly M, and (for nodes marked complete) every applicable grounding of L in N
% realises an L-edge out of N. Distinct nodes get distinct valuations.
%
% Input facts (see solver.py):
%   inst(I). node(I,N). edge(I,N,M,L). label(L). complete(I,N).
%   cand(I,O)        candidate objects 1..max_objects of graph I
%   pslot(P)         predicate slots 1..max_predicates
%   max_pred_arity(A). max_action_arity(K).
%   fixed_* facts pin a model for verification (fixed_model.lp).

#const del_in_pre = 1.
#defined drop/4. #defined soft/0. #defined fixobj/2. #defined complete/2.
% fmode (fixed_model.lp): the lifted model is given as facts; the choices below are off,
% so the grounder evaluates schemas, groundings and effects and only valuations remain.
#defined fmode/0.

% ---------------------------------------------------------------- objects
{ obj(I,O) } :- cand(I,O).
obj(I,O) :- cand(I,O), fixobj(I,N), O <= N.        % exact object count when given
:- obj(I,O), fixobj(I,N), O > N.
:- obj(I,O), cand(I,O-1), not obj(I,O-1).          % objects are a prefix 1..n
:- inst(I), not obj(I,1).

% ---------------------------------------------------------------- predicates
{ pred(P) } :- pslot(P), not fmode.
:- pred(P), pslot(P-1), not pred(P-1).             % used slots are a prefix
1 { parity(P,A) : A = 0..Amax } 1 :- pred(P), max_pred_arity(Amax), not fmode.
:- parity(P,A), parity(P-1,B), A < B.              % arity non-decreasing over slots
% Predicate symmetry: slots of one arity are interchangeable, so among them only models
% whose predicates are numbered in order of first use are kept. First use: the smallest
% schema position 16*L + 4*X + Y of a precondition or add effect mentioning the predicate
% (every used predicate has one: inschema/1 below). Sorting a model's same-arity
% predicates by it gives such a model, so no model is lost. (A given model, fmode, keeps
% its numbering.)
puse(P,16*L+4*X+Y) :- pre(L,P,X,Y).
puse(P,16*L+4*X+Y) :- add(L,P,X,Y).
pfirst(P,F) :- pred(P), F = #min { U : puse(P,U) }, F < #sup.
:- parity(P,A), parity(P-1,A), pfirst(P,F), pfirst(P-1,G), G > F, not fmode.

% ---------------------------------------------------------------- actions
% label_arity(L,K): label L's own bound (the per-label arity tiers), else max_action_arity
#defined label_arity/2.
lbounded(L) :- label_arity(L,_).
amax(L,K) :- label_arity(L,K).
amax(L,K) :- label(L), max_action_arity(K), not lbounded(L).
1 { aarity(L,K) : K = 0..Kmax } 1 :- amax(L,Kmax), not fmode.
par(L,X) :- aarity(L,K), X = 1..K.
{ neq(L,X,Y) } :- par(L,X), par(L,Y), X < Y, not fmode.

% schema atoms: predicate P over parameters (X,Y); 0 = no argument
satom(L,P,0,0) :- label(L), parity(P,0).
satom(L,P,X,0) :- par(L,X), parity(P,1).
% binary atoms over two distinct parameters: p(X,X) would be a unary predicate in disguise
satom(L,P,X,Y) :- par(L,X), par(L,Y), X != Y, parity(P,2).

{ pre(L,P,X,Y) ; add(L,P,X,Y) ; del(L,P,X,Y) } :- satom(L,P,X,Y), not fmode.
:- add(L,P,X,Y), pre(L,P,X,Y).                      % adding a precondition is a no-op
:- del(L,P,X,Y), not pre(L,P,X,Y), del_in_pre = 1.  % deletes are preconditions
:- add(L,P,X,Y), del(L,P,X,Y).
changes(L) :- add(L,_,_,_).
changes(L) :- del(L,_,_,_).
:- label(L), not changes(L).

% Parameter symmetry: the parameters of an action are interchangeable (renaming them gives
% an equivalent model), so only models whose parameters are sorted by a key (descending,
% ties allowed) are kept. A parameter's key sums a weight per schema atom mentioning it,
% by kind (pre, add, del), the predicate's arity and the parameter's argument position; it
% depends neither on the other parameters' numbers nor on the predicate slot, so sorting a
% model's parameters by key, then renumbering its predicates and objects by first use
% (the symmetry constraints above and below), keeps every constraint: no model is lost.
% On with the fact param_symmetry (solver.py: the CEGAR proposer, and the joint program
% with ASPAbstractionSolver(param_symmetry=True)); off with hints or types (they name
% parameters by position) and for a given model. It speeds up refuting arity-3 tiers
% (hanoi1op_3x2 objects<=6 predicates<=1 arity<=3: over 25 s -> 5.9 s; blocks4ops_3
% objects<=3 predicates<=1 arity<=3: 12.8 s -> 2.4 s) but slowed the search for the
% blocks4ops model (benchmark row 29.8 s without it, no model in 120 s with it, one run
% each), so the joint program leaves it off by default.
% (One aggregate compares two keys: a #sum bound to a variable would ground every value.)
#defined param_symmetry/0.
pweight(pre,1,1,1). pweight(pre,2,1,3). pweight(pre,2,2,9).
pweight(add,1,1,27). pweight(add,2,1,81). pweight(add,2,2,243).
pweight(del,1,1,729). pweight(del,2,1,2187). pweight(del,2,2,6561).
pmention(L,X,pre,A,1,P,Y) :- param_symmetry, pre(L,P,X,Y), parity(P,A), A >= 1, X > 0.
pmention(L,Y,pre,2,2,P,X) :- param_symmetry, pre(L,P,X,Y), parity(P,2), Y > 0.
pmention(L,X,add,A,1,P,Y) :- param_symmetry, add(L,P,X,Y), parity(P,A), A >= 1, X > 0.
pmention(L,Y,add,2,2,P,X) :- param_symmetry, add(L,P,X,Y), parity(P,2), Y > 0.
pmention(L,X,del,A,1,P,Y) :- param_symmetry, del(L,P,X,Y), parity(P,A), A >= 1, X > 0.
pmention(L,Y,del,2,2,P,X) :- param_symmetry, del(L,P,X,Y), parity(P,2), Y > 0.
:- par(L,X), par(L,X+1), param_symmetry, not fmode, not anyhint,
   #sum { W,1,K,A,Q,P,Y : pmention(L,X,K,A,Q,P,Y), pweight(K,A,Q,W) ;
          -W,2,K,A,Q,P,Y : pmention(L,X+1,K,A,Q,P,Y), pweight(K,A,Q,W) } < 0.

% every parameter is mentioned by the schema
mentions(L,X) :- pre(L,_,X,_).   mentions(L,X) :- pre(L,_,_,X).
mentions(L,X) :- add(L,_,X,_).   mentions(L,X) :- add(L,_,_,X).
:- par(L,X), not mentions(L,X).

% a predicate that no schema mentions is useless
inschema(P) :- pre(_,P,_,_).  inschema(P) :- add(_,P,_,_).
:- pred(P), not inschema(P).
fluent(P) :- add(_,P,_,_).
fluent(P) :- del(_,P,_,_).
static(P) :- pred(P), not fluent(P).

% ---------------------------------------------------------------- groundings
% tuples (A,B,C) of objects for the parameters, 0-padded
tup(I,L,(0,0,0)) :- inst(I), aarity(L,0).
tup(I,L,(A,0,0)) :- aarity(L,1), obj(I,A), tfit(I,L,1,A).
tup(I,L,(A,B,0)) :- aarity(L,2), obj(I,A), obj(I,B), not bad2(L,A,B), tfit(I,L,1,A),
                    tfit(I,L,2,B).
tup(I,L,(A,B,C)) :- aarity(L,3), obj(I,A), obj(I,B), obj(I,C), not bad3(L,A,B,C),
                    tfit(I,L,1,A), tfit(I,L,2,B), tfit(I,L,3,C).
% fixed parameter types (fptype/3, from hints: every edge of L binds parameter K to an
% object of type T) restrict the groundings already when grounding
#defined fptype/3.
fixedpt(L,K) :- fptype(L,K,_).
tfit(I,L,K,O) :- fptype(L,K,T), otype(I,O,T).
tfit(I,L,K,O) :- label(L), K = 1..3, cand(I,O), not fixedpt(L,K).
bad2(L,A,A) :- neq(L,1,2), cand(_,A).
bad3(L,A,B,C) :- aarity(L,3), cand(I,A), cand(I,B), cand(I,C), neq(L,1,2), A = B.
bad3(L,A,B,C) :- aarity(L,3), cand(I,A), cand(I,B), cand(I,C), neq(L,1,3), A = C.
bad3(L,A,B,C) :- aarity(L,3), cand(I,A), cand(I,B), cand(I,C), neq(L,2,3), B = C.

targ(T,0,0) :- tup(_,_,T).
targ((A,B,C),1,A) :- tup(_,_,(A,B,C)).
targ((A,B,C),2,B) :- tup(_,_,(A,B,C)), B > 0.
targ((A,B,C),3,C) :- tup(_,_,(A,B,C)), C > 0.

% ground atoms (P,O1,O2) of graph I
gatom(I,P,0,0)  :- inst(I), parity(P,0).
gatom(I,P,O,0)  :- obj(I,O), parity(P,1).
gatom(I,P,O,O2) :- obj(I,O), obj(I,O2), parity(P,2).

% ---------------------------------------------------------------- valuations
% Only the roots of a spanning forest (troot/2, tree/4: computed by breadth-first search
% over the edges) choose their valuation; every other node's valuation follows from its
% tree parent through the single grounding tmap/5 of the tree edge (inertia + effects,
% add wins). This keeps the search to root valuations, schemas and groundings.
{ val(I,N,P,O1,O2) : gatom(I,P,O1,O2) } :- troot(I,N).
1 { tmap(I,N,M,L,(A,B,C)) : tup(I,L,(A,B,C)), hfit(I,N,M,L,1,A), hfit(I,N,M,L,2,B),
                                hfit(I,N,M,L,3,C) } 1 :- tree(I,N,M,L).
emap(I,N,M,L,T) :- tmap(I,N,M,L,T).
% (the effects of an edge's grounding, eadd/7 and edel/7 below, are collected per edge,
% so inertia grounds over tree edges x ground atoms)
val(I,M,P,O1,O2) :- tree(I,N,M,L), eadd(I,N,M,L,P,O1,O2).
val(I,M,P,O1,O2) :- tree(I,N,M,L), val(I,N,P,O1,O2), not edel(I,N,M,L,P,O1,O2).
% Object symmetry: without hints or types, objects are interchangeable, so only models
% whose objects are numbered in order of first use along the tree groundings (tord/3:
% breadth-first position of the tree edge into a node; positions 3T+K for parameter K)
% are kept. Any model becomes such a model by renaming its objects.
#defined tord/3.
anyhint :- hint(_,_,_,_,_,_).
anyhint :- otype(_,_,_).
anyhint :- fptype(_,_,_).
touse(I,O,3*T+1) :- tmap(I,N,M,L,(O,_,_)), tord(I,M,T), O > 0.
touse(I,O,3*T+2) :- tmap(I,N,M,L,(_,O,_)), tord(I,M,T), O > 0.
touse(I,O,3*T+3) :- tmap(I,N,M,L,(_,_,O)), tord(I,M,T), O > 0.
spos(I,S) :- tord(I,_,T), S = 3*T+1..3*T+3.
ubefore(I,O,S+1) :- touse(I,O,S), spos(I,S+1).
ubefore(I,O,S+1) :- ubefore(I,O,S), spos(I,S+1).
:- not anyhint, touse(I,O,S), O > 1, not ubefore(I,O-1,S).

% static atoms have one value per graph
sval(I,P,O1,O2) :- val(I,N,P,O1,O2), static(P), root(I,N).
:- static(P), node(I,N), gatom(I,P,O1,O2), val(I,N,P,O1,O2), not sval(I,P,O1,O2).
:- static(P), node(I,N), sval(I,P,O1,O2), not val(I,N,P,O1,O2).
root(I,N) :- node(I,N), not node(I,M) : node(I,M), M < N.

differ(I,N,M) :- node(I,N), node(I,M), N < M, gatom(I,P,O1,O2),
                 val(I,N,P,O1,O2), not val(I,M,P,O1,O2).
differ(I,N,M) :- node(I,N), node(I,M), N < M, gatom(I,P,O1,O2),
                 not val(I,N,P,O1,O2), val(I,M,P,O1,O2).
:- node(I,N), node(I,M), N < M, not differ(I,N,M).

% ---------------------------------------------------------------- transitions
% A grounding is not applicable when a precondition fails for the objects it binds to
% the precondition's parameters; the failures are collected per parameter pair and
% binding first (pfail/7), so this grounds over nodes x groundings x parameter pairs,
% not nodes x groundings x schema atoms.
pfail(I,N,L,X,Y,O1,O2) :- node(I,N), pre(L,P,X,Y), gatom(I,P,O1,O2), not val(I,N,P,O1,O2).
notapp(I,N,L,T) :- pfail(I,N,L,X,Y,O1,O2), tup(I,L,T), targ(T,X,O1), targ(T,Y,O2).
app(I,N,L,T) :- node(I,N), tup(I,L,T), not notapp(I,N,L,T).


% every edge is realised by exactly one applicable grounding (the tree edges by theirs):
% distinct groundings applicable in one node give distinct successors, so in a complete
% node the applicable groundings of L are exactly as many as its L-edges (outdeg/4)
{ emap(I,N,M,L,(A,B,C)) : tup(I,L,(A,B,C)), hfit(I,N,M,L,1,A), hfit(I,N,M,L,2,B),
                            hfit(I,N,M,L,3,C) } 1 :- edge(I,N,M,L), not tree(I,N,M,L).
outdeg(I,N,L,D) :- node(I,N), label(L), D = #count { M : edge(I,N,M,L) }.
:- complete(I,N), outdeg(I,N,L,D), not D { app(I,N,L,T) : tup(I,L,T) } D, not soft.
mapped(I,N,M,L) :- emap(I,N,M,L,_).
:- edge(I,N,M,L), not drop(I,N,M,L), not mapped(I,N,M,L).
:- emap(I,N,M,L,T), not app(I,N,L,T).
% ... whose successor is exactly M (add wins over delete, as in PDDL). The grounding of
% an edge enters through its parameter bindings (ebind/6: parameter X is object O), and
% its ground effects (eadd/7, edel/7) are derived from the lifted effects and those
% bindings, so the successor constraints ground over edges x ground atoms, and the
% effect rules over edges x schema atoms x bindings, not over edges x groundings x
% atoms. An atom that changes along the edge must be an effect, so it may only mention
% the grounding's objects (moved/4 against eused/5: implied, but it prunes groundings
% early).
ebind(I,N,M,L,X,O) :- emap(I,N,M,L,T), targ(T,X,O), X > 0.
eused(I,N,M,L,O) :- ebind(I,N,M,L,_,O).
eadd(I,N,M,L,P,0,0) :- mapped(I,N,M,L), add(L,P,0,0).
eadd(I,N,M,L,P,O,0) :- add(L,P,X,0), X > 0, ebind(I,N,M,L,X,O).
eadd(I,N,M,L,P,O1,O2) :- add(L,P,X,Y), Y > 0, ebind(I,N,M,L,X,O1), ebind(I,N,M,L,Y,O2).
edel(I,N,M,L,P,0,0) :- mapped(I,N,M,L), del(L,P,0,0).
edel(I,N,M,L,P,O,0) :- del(L,P,X,0), X > 0, ebind(I,N,M,L,X,O).
edel(I,N,M,L,P,O1,O2) :- del(L,P,X,Y), Y > 0, ebind(I,N,M,L,X,O1), ebind(I,N,M,L,Y,O2).
up(I,N,M,P,O1,O2) :- edge(I,N,M,_), gatom(I,P,O1,O2), val(I,M,P,O1,O2),
                     not val(I,N,P,O1,O2).
down(I,N,M,P,O1,O2) :- edge(I,N,M,_), gatom(I,P,O1,O2), not val(I,M,P,O1,O2),
                       val(I,N,P,O1,O2).
moved(I,N,M,O) :- up(I,N,M,_,O,_), O > 0.    moved(I,N,M,O) :- up(I,N,M,_,_,O), O > 0.
moved(I,N,M,O) :- down(I,N,M,_,O,_), O > 0.  moved(I,N,M,O) :- down(I,N,M,_,_,O), O > 0.
:- mapped(I,N,M,L), moved(I,N,M,O), not eused(I,N,M,L,O).
:- mapped(I,N,M,L), up(I,N,M,P,O1,O2), not eadd(I,N,M,L,P,O1,O2).
:- mapped(I,N,M,L), down(I,N,M,P,O1,O2), not edel(I,N,M,L,P,O1,O2).
:- eadd(I,N,M,L,P,O1,O2), not val(I,M,P,O1,O2).
:- edel(I,N,M,L,P,O1,O2), not eadd(I,N,M,L,P,O1,O2), val(I,M,P,O1,O2).
% Effective adds (on with the fact effective_adds; solver.py: ASPAbstractionSolver(
% effective_adds=True)): an edge's ground add effects are false before the edge, so every
% ground effect is a change (deletes are preconditions, so true before); as the
% state-constraint option of Rodriguez et al. (KR 2021). It leaves out models with a
% redundant add, which no natural domain of ../shared/graphs needs, and it is the
% strongest help found for the distinct-valuation constraints above, which make the
% arity-3 tiers hard (without them hanoi1op_3x2's 5-object tier is solved in under 2 s,
% with them in 10 s in 1 of 6 seeded runs). hanoi1op_3x2 objects<=5 predicates<=2
% arity<=3: a model within 10 s in 5 of 6 seeded runs instead of 1 of 6; objects<=3
% predicates<=3 refuted in 19 s instead of over 30 s. Off by default: blocks4ops' search
% took 22, 41 and 55 s with it against 18 s without (one run on the same host), and the
% default search of hanoi1op still found no model in 240 s. A model it learns is checked
% by the verifier as usual; valuations for a given model (fmode) do not use it.
#defined effective_adds/0.
:- effective_adds, eadd(I,N,M,L,P,O1,O2), val(I,N,P,O1,O2), not fmode.

% completeness: every applicable grounding in a complete node realises an edge
realised(I,N,L,T) :- emap(I,N,_,L,T).
:- complete(I,N), app(I,N,L,T), not realised(I,N,L,T).
% A ball's boundary node (fulldeg/4: its out-degree per label in the whole graph the
% ball was cut from) is not complete here, but its edges leaving the ball exist: as in a
% complete node, its applicable groundings are exactly as many as its edges there
% (each realises one distinct edge of the whole graph). The realised ones are the
% ball's edges; the rest leave the ball and are not counted as unobserved.
#defined fulldeg/4.
bounded(I,N) :- fulldeg(I,N,_,_).
:- fulldeg(I,N,L,D), not D { app(I,N,L,T) : tup(I,L,T) } D, not soft.
% open nodes: count applicable groundings that realise no observed edge
unobserved(I,N,L,T) :- node(I,N), not complete(I,N), not bounded(I,N), app(I,N,L,T),
                       not realised(I,N,L,T).

% ---------------------------------------------------------------- preferences
#minimize { 1@3,I,N,L,T : unobserved(I,N,L,T) }.
#minimize { 1@2,I,O : obj(I,O) }.
#minimize { 3@1,P : pred(P) ; A@1,p,P : parity(P,A) ; 2@1,L,X : par(L,X) ;
            1@1,pre,L,P,X,Y : pre(L,P,X,Y) ; 1@1,add,L,P,X,Y : add(L,P,X,Y) ;
            1@1,del,L,P,X,Y : del(L,P,X,Y) ; 1@1,neq,L,X,Y : neq(L,X,Y) }.

#show obj/2. #show pred/1. #show parity/2. #show aarity/2. #show neq/3.
#show pre/4. #show add/4. #show del/4. #show val/5. #show static/1.
#show unobserved/4. #show emap/5.

% ---------------------------------------------------------------- entity hints
% hint(I,N,M,L,K,O): the demonstrations of edge N -L-> M acted on object O as the action's
% K-th parameter (hints.py). The action needs at least K parameters and the edge's
% grounding binds parameter K to O. hfit/6 (values a grounding may take at position K)
% is derived from facts only, so the grounder drops every grounding a hint excludes.
#defined hint/6.
hinted(I,N,M,L,K) :- hint(I,N,M,L,K,_).
hfit(I,N,M,L,K,O) :- hint(I,N,M,L,K,O).
hfit(I,N,M,L,K,O) :- edge(I,N,M,L), K = 1..3, cand(I,O), not hinted(I,N,M,L,K).
hfit(I,N,M,L,K,0) :- edge(I,N,M,L), K = 1..3, not hinted(I,N,M,L,K).
:- hint(I,N,M,L,K,O), aarity(L,A), A < K.

% ---------------------------------------------------------------- entity types
% otype(I,O,T): object O of graph I has perception label T (hints.py). When present,
% every predicate argument and every action parameter gets one type, schemas are
% type-correct, groundings bind objects of the parameter's type, and valuations hold
% only type-correct atoms. Hinted parameters take the hinted object's type.
#defined otype/3.
typed :- otype(_,_,_).
otyp(T) :- otype(_,_,T).
1 { qtype(P,1,T) : otyp(T) } 1 :- pred(P), parity(P,A), A >= 1, typed.
1 { qtype(P,2,T) : otyp(T) } 1 :- pred(P), parity(P,2), typed.
1 { ptype(L,X,T) : otyp(T) } 1 :- par(L,X), typed.
:- hint(I,N,M,L,K,O), otype(I,O,T), par(L,K), not ptype(L,K,T).
:- fptype(L,K,T), par(L,K), not ptype(L,K,T).
wrongarg(L,P,X,Y) :- satom(L,P,X,Y), X > 0, qtype(P,1,T), not ptype(L,X,T).
wrongarg(L,P,X,Y) :- satom(L,P,X,Y), Y > 0, qtype(P,2,T), not ptype(L,Y,T).
:- pre(L,P,X,Y), wrongarg(L,P,X,Y).
:- add(L,P,X,Y), wrongarg(L,P,X,Y).
:- del(L,P,X,Y), wrongarg(L,P,X,Y).
:- emap(I,N,M,L,(A,B,C)), A > 0, ptype(L,1,T), not otype(I,A,T).
:- emap(I,N,M,L,(A,B,C)), B > 0, ptype(L,2,T), not otype(I,B,T).
:- emap(I,N,M,L,(A,B,C)), C > 0, ptype(L,3,T), not otype(I,C,T).
:- val(I,N,P,O1,O2), O1 > 0, qtype(P,1,T), not otype(I,O1,T).
:- val(I,N,P,O1,O2), O2 > 0, qtype(P,2,T), not otype(I,O2,T).
#show qtype/3. #show ptype/3.
