# expect: 5:22 not valid UTF-8 (byte 0xe9)
cabletree: 1
trees:
  t:
    behaviour: Wait  été
