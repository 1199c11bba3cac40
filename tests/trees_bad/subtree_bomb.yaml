# expect: 5:3 tree 'level0' expands to more than 5000 nodes
cabletree: 1
main: level0
trees:
  level0:
    sequence: {memory: true, children: [{subtree: level1}, {subtree: level1}]}
  level1:
    sequence: {memory: true, children: [{subtree: level2}, {subtree: level2}]}
  level2:
    sequence: {memory: true, children: [{subtree: level3}, {subtree: level3}]}
  level3:
    sequence: {memory: true, children: [{subtree: level4}, {subtree: level4}]}
  level4:
    sequence: {memory: true, children: [{subtree: level5}, {subtree: level5}]}
  level5:
    sequence: {memory: true, children: [{subtree: level6}, {subtree: level6}]}
  level6:
    sequence: {memory: true, children: [{subtree: level7}, {subtree: level7}]}
  level7:
    sequence: {memory: true, children: [{subtree: level8}, {subtree: level8}]}
  level8:
    sequence: {memory: true, children: [{subtree: level9}, {subtree: level9}]}
  level9:
    sequence: {memory: true, children: [{subtree: level10}, {subtree: level10}]}
  level10:
    sequence: {memory: true, children: [{subtree: level11}, {subtree: level11}]}
  level11:
    sequence: {memory: true, children: [{subtree: level12}, {subtree: level12}]}
  level12:
    sequence: {memory: true, children: [{subtree: level13}, {subtree: level13}]}
  level13:
    {behaviour: Wait, params: {duration_s: 0.1}}
