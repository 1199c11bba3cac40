# expect: 6:22 output port 'width_m' of 'GraspCable' must name a blackboard key
cabletree: 1
trees:
  t:
    behaviour: GraspCable
    ports: {width_m: 0.002}
