# expect: 12:35 subtree cycle: a -> b -> a
cabletree: 1
main: a
trees:
  a:
    sequence:
      memory: true
      children:
        - behaviour: Wait
          params: {duration_s: 1.0}
        - subtree: b
  b: {inverter: {child: {subtree: a}}}
