# expect: 6:5 YAML syntax error
cabletree: 1
trees:
  t:
    behaviour: [GraspCable
main: t
