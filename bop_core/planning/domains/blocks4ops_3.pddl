; 3 blocks on the table, hand empty; goal: one tower.
(define (problem blocks4ops_3)
  (:domain blocks4ops)
  (:objects b1 b2 b3)
  (:init
    (ontable b1)
    (ontable b2)
    (ontable b3)
    (clear b1)
    (clear b2)
    (clear b3)
    (handempty))
  (:goal (and (on b1 b2) (on b2 b3))))
