; An agent walks on a grid of cells (learner-strips "grid1ops", label "single"): one step
; to a 4-neighbour cell. (adjacent ?a ?b) is static.
(define (domain grid)
  (:requirements :strips)
  (:predicates
    (agent-at ?c)
    (adjacent ?a ?b))
  (:action step
    :parameters (?from ?to)
    :precondition (and (agent-at ?from) (adjacent ?from ?to))
    :effect (and (agent-at ?to) (not (agent-at ?from)))))
