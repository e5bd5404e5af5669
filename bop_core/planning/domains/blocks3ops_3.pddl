; 3 blocks on the table; goal: one tower b1 on ... on b3.
(define (problem blocks3ops_3)
  (:domain blocks3ops)
  (:objects b1 b2 b3)
  (:init
    (ontable b1)
    (ontable b2)
    (ontable b3)
    (clear b1)
    (clear b2)
    (clear b3))
  (:goal (and (on b1 b2) (on b2 b3))))
