# expect: 6:7 unknown key 'children' in 'retry' (did you mean 'child'?)
cabletree: 1
trees:
  t:
    retry:
      children: [{behaviour: Wait, params: {duration_s: 1.0}}]
      num_failures: 2
