# expect: 7:3 duplicate key 't' (first at line 4)
cabletree: 1
trees:
  t:
    behaviour: Wait
    params: {duration_s: 1.0}
  t:
    behaviour: Wait
    params: {duration_s: 2.0}
