; Two pallets, two locations (objects o1..o4 of paper section 6.1.2): the forklift starts
; at o3 with pallet o1 beside it and pallet o2 at o4. Its reachable state space is the
; 16-node graph the abstraction is learned from. The goal swaps the pallets.
(define (problem forklift_2p2l)
  (:domain forklift)
  (:objects o1 o2 o3 o4)
  (:init
    (forklift_at o3)
    (free_location o4)
    (free_forklift)
    (at o1 o3)
    (at o2 o4))
  (:goal (and (at o1 o4) (at o2 o3))))
