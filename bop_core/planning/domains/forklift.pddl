; Forklift multiple-pallet storage domain: the "Full Domain Graph" model of the paper,
; section 6.1.2 (the interpreted ASP output). Untyped STRIPS; objects are pallets and
; locations. (free_location ?l): the forklift is not at location ?l.
(define (domain forklift)
  (:requirements :strips)
  (:predicates
    (free_location ?l)
    (forklift_at ?l)
    (loaded_pallet ?p)
    (free_forklift)
    (at ?p ?l))
  ; drive the forklift from location ?x2 to location ?x1
  (:action move
    :parameters (?x1 ?x2)
    :precondition (and (free_location ?x1) (forklift_at ?x2))
    :effect (and (forklift_at ?x1) (free_location ?x2)
                 (not (free_location ?x1)) (not (forklift_at ?x2))))
  ; put the carried pallet ?x1 down at the forklift's location ?x2
  (:action unload
    :parameters (?x1 ?x2)
    :precondition (and (forklift_at ?x2) (loaded_pallet ?x1))
    :effect (and (free_forklift) (at ?x1 ?x2) (not (loaded_pallet ?x1))))
  ; pick up pallet ?x1 standing at the forklift's location ?x2
  (:action load
    :parameters (?x1 ?x2)
    :precondition (and (free_forklift) (forklift_at ?x2) (at ?x1 ?x2))
    :effect (and (loaded_pallet ?x1) (not (free_forklift)) (not (at ?x1 ?x2)))))
