# expect: 3:10 cannot import 'subtrees/regrasp_nope.yaml': file not found
cabletree: 1
import: [subtrees/regrasp_nope.yaml]
trees:
  t: {subtree: emergency_regrasp}
