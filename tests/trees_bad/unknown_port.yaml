# expect: 6:23 behaviour 'MoveToJack' has no port 'jackpose' (did you mean 'jack_pose'?)
cabletree: 1
trees:
  t:
    behaviour: MoveToJack
    ports: {jackpose: "{jack}"}
