# expect: 6:24 bad blackboard reference '{jack pose}'
cabletree: 1
trees:
  t:
    behaviour: MoveToJack
    ports: {jack_pose: "{jack pose}"}
