; 4 blocks on the table; goal: one tower b1 on ... on b4.
(define (problem blocks3ops_4)
  (:domain blocks3ops)
  (:objects b1 b2 b3 b4)
  (:init
    (ontable b1)
    (ontable b2)
    (ontable b3)
    (ontable b4)
    (clear b1)
    (clear b2)
    (clear b3)
    (clear b4))
  (:goal (and (on b1 b2) (on b2 b3) (on b3 b4))))
