# expect: 5:5 unknown node type 'sequense' (did you mean 'sequence'?)
cabletree: 1
trees:
  t:
    sequense:
      memory: true
      children: [{behaviour: Wait, params: {duration_s: 1}}]
