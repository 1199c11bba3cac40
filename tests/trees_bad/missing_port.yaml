# expect: 8:11 behaviour 'AlignPlug' needs its input port 'jack_pose' (Pose) wired
cabletree: 1
trees:
  t:
    sequence:
      memory: true
      children:
        - behaviour: AlignPlug
          params: {max_angle_rad: 0.05}
