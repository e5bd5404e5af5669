% Pins the lifted model (used to find valuations of a new graph for a learned domain).
% The model enters as facts (fmode switches the model choices of strips.lp off), so the
% grounder evaluates the schemas and only the valuations and groundings are searched.
#defined fneq/3. #defined fpre/4. #defined fadd/4. #defined fdel/4.
% Facts: fpred(P). fparity(P,A). faarity(L,K). fneq(L,X,Y). fpre(L,P,X,Y).
%        fadd(L,P,X,Y). fdel(L,P,X,Y).
fmode.
pred(P) :- fpred(P).
parity(P,A) :- fparity(P,A).
aarity(L,K) :- faarity(L,K).
neq(L,X,Y) :- fneq(L,X,Y).
pre(L,P,X,Y) :- fpre(L,P,X,Y).
add(L,P,X,Y) :- fadd(L,P,X,Y).
del(L,P,X,Y) :- fdel(L,P,X,Y).
