# expect: 5:6 subtree 'align_and_insert' needs its input port 'jack_pose' wired
cabletree: 1
import: [../../trees/subtrees/insert.yaml]
trees:
  t: {subtree: align_and_insert, ports: {inserted: "{done}"}}
