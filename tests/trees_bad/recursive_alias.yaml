# expect: 5:15 recursive alias
cabletree: 1
trees:
  t: {behaviour: Wait, params: {duration_s: 1.0}}
notes: {self: &loop [1, *loop]}
