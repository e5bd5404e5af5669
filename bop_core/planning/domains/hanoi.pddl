; Towers of Hanoi (learner-strips "hanoi1op"): pegs and discs are objects; (smaller ?x ?y)
; is static and says that ?y may be put on ?x (?x is a peg or a larger disc).
(define (domain hanoi)
  (:requirements :strips :equality)
  (:predicates
    (clear ?x)
    (on ?x ?y)
    (smaller ?x ?y))
  (:action move
    :parameters (?disc ?from ?to)
    :precondition (and (smaller ?to ?disc) (on ?disc ?from) (clear ?disc) (clear ?to)
                       (not (= ?from ?to)))
    :effect (and (clear ?from) (on ?disc ?to) (not (on ?disc ?from)) (not (clear ?to)))))
