# expect: 6:26 unsupported YAML tag 'tag:yaml.org,2002:python/object/apply:os.system'
cabletree: 1
trees:
  t:
    behaviour: Wait
    params: {duration_s: !!python/object/apply:os.system ["echo owned"]}
