# expect: 6:23 parameter 'gripper' must be one of moving, fixed, got 'movng' (did you mean 'moving'?)
cabletree: 1
trees:
  t:
    behaviour: OpenGripper
    params: {gripper: movng}
