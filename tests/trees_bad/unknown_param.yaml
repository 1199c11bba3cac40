# expect: 7:7 behaviour 'GraspCable' has no parameter 'curent_ma' (did you mean 'current_ma'?)
cabletree: 1
trees:
  t:
    behaviour: GraspCable
    params:
      curent_ma: 200
