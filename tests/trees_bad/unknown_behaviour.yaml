# expect: 5:16 unknown behaviour 'GraspCabel' (did you mean 'GraspCable'?)
cabletree: 1
trees:
  t:
    behaviour: GraspCabel
