# expect: 7:19 parameter 'current_ma' must be >= 1
cabletree: 1
trees:
  t:
    behaviour: GraspCable
    params:
      current_ma: -5.0
