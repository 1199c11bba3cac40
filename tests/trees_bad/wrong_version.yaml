# expect: 2:12 unsupported schema version 2
cabletree: 2
trees:
  t: {behaviour: Wait, params: {duration_s: 1.0}}
