# expect: 5:16 unknown subtree 'folow_to_end' (did you mean 'follow_to_end'?)
cabletree: 1
import: [../../trees/subtrees/follow.yaml]
trees:
  t: {subtree: folow_to_end}
