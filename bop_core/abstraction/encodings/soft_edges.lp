% Diagnosis: lets the solver drop observed edges (at the highest priority cost) so that
% the dropped ones name the transitions no model within the bounds can explain.
soft.  % (disables the exact applicable-grounding count of strips.lp)
{ drop(I,N,M,L) } :- edge(I,N,M,L).
#minimize { 1@5,I,N,M,L : drop(I,N,M,L) }.
#show drop/4.
