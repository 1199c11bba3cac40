# expect: 5:5 'selector' needs 'memory:' (true or false)
cabletree: 1
trees:
  t:
    selector:
      children:
        - behaviour: AtWorkspaceBound
        - behaviour: Wait
          params: {duration_s: 0.5}
