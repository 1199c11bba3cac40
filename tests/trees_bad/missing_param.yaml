# expect: 5:5 behaviour 'OpenGripper' needs parameter 'gripper'
cabletree: 1
trees:
  t:
    behaviour: OpenGripper
    name: release
