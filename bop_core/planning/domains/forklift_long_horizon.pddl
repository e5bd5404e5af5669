; Long-horizon task of paper section 5.2.2: two pallets at two pick-up locations go to two
; distinct drop-off zones. The forklift is parked at drop-off zone 2, so the shortest plan
; has eight operators: move, load, move, unload for each pallet.
(define (problem forklift_long_horizon)
  (:domain forklift)
  (:objects pallet1 pallet2 pickup1 pickup2 zone1 zone2)
  (:init
    (forklift_at zone2)
    (free_location pickup1)
    (free_location pickup2)
    (free_location zone1)
    (free_forklift)
    (at pallet1 pickup1)
    (at pallet2 pickup2))
  (:goal (and (at pallet1 zone1) (at pallet2 zone2))))
