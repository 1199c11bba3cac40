# expect: 6:24 port 'jack_pose' of 'AlignPlug': expects Pose, got str 'over there'
cabletree: 1
trees:
  t:
    behaviour: AlignPlug
    ports: {jack_pose: over there}
