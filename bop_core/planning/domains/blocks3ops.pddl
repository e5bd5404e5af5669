; Blocks world with three actions and no gripper (learner-strips "blocks3ops"):
; newtower moves a block onto the table, stack moves a block from the table onto another,
; move moves a block from one block onto another.
(define (domain blocks3ops)
  (:requirements :strips :equality)
  (:predicates
    (on ?x ?y)
    (ontable ?x)
    (clear ?x))
  (:action newtower
    :parameters (?x ?y)
    :precondition (and (clear ?x) (on ?x ?y))
    :effect (and (ontable ?x) (clear ?y) (not (on ?x ?y))))
  (:action stack
    :parameters (?x ?y)
    :precondition (and (clear ?x) (ontable ?x) (clear ?y) (not (= ?x ?y)))
    :effect (and (on ?x ?y) (not (ontable ?x)) (not (clear ?y))))
  (:action move
    :parameters (?x ?y ?z)
    :precondition (and (clear ?x) (on ?x ?y) (clear ?z) (not (= ?x ?z)) (not (= ?y ?z)))
    :effect (and (on ?x ?z) (clear ?y) (not (on ?x ?y)) (not (clear ?z)))))
