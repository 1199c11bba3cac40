# expect: 7:14 merge keys ('<<') are not supported
cabletree: 1
base: &base {duration_s: 1.0}
trees:
  t:
    behaviour: Wait
    params: {<<: *base}
