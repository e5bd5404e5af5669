% Pins the lifted model (used to find valuations of a new graph for a learned domain).
#defined fneq/3. #defined fpre/4. #defined fadd/4. #defined fdel/4.
% Facts: fpred(P). fparity(P,A). faarity(L,K). fneq(L,X,Y). fpre(L,P,X,Y).
%        fadd(L,P,X,Y). fdel(L,P,X,Y).
:- pred(P), not fpred(P).          :- fpred(P), not pred(P).
:- parity(P,A), not fparity(P,A).
:- aarity(L,K), not faarity(L,K).
:- neq(L,X,Y), not fneq(L,X,Y).    :- fneq(L,X,Y), not neq(L,X,Y).
:- pre(L,P,X,Y), not fpre(L,P,X,Y). :- fpre(L,P,X,Y), not pre(L,P,X,Y).
:- add(L,P,X,Y), not fadd(L,P,X,Y). :- fadd(L,P,X,Y), not add(L,P,X,Y).
:- del(L,P,X,Y), not fdel(L,P,X,Y). :- fdel(L,P,X,Y), not del(L,P,X,Y).
