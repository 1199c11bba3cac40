# expect: 10:53 port 'jack_pose' of 'AlignPlug' reads '/pose' as Pose, but port 'travelled_m' of 'AtWorkspaceBound'
cabletree: 1
trees:
  t:
    sequence:
      memory: true
      children:
        - behaviour: AtWorkspaceBound
          ports: {travelled_m: "{pose}"}
        - {behaviour: AlignPlug, ports: {jack_pose: "{pose}"}}
