; 2 blocks on the table, hand empty; goal: one tower.
(define (problem blocks4ops_2)
  (:domain blocks4ops)
  (:objects b1 b2)
  (:init
    (ontable b1)
    (ontable b2)
    (clear b1)
    (clear b2)
    (handempty))
  (:goal (and (on b1 b2))))
