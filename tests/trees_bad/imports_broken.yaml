# expect: syntax_error.yaml:6:5 YAML syntax error
cabletree: 1
import: [syntax_error.yaml]
trees:
  t: {behaviour: Wait, params: {duration_s: 1.0}}
