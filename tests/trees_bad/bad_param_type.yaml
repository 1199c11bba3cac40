# expect: 6:43 parameter 'current_ma' expects float, got str 'lots'
cabletree: 1
trees:
  t:
    behaviour: GraspCable
    params: {gripper: moving, current_ma: lots}
