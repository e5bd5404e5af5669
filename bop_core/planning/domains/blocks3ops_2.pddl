; 2 blocks on the table; goal: one tower b1 on ... on b2.
(define (problem blocks3ops_2)
  (:domain blocks3ops)
  (:objects b1 b2)
  (:init
    (ontable b1)
    (ontable b2)
    (clear b1)
    (clear b2))
  (:goal (and (on b1 b2))))
