cabletree: 1
doc: Regrasps used while following a cable.
trees:
  emergency_regrasp:
    doc: >-
      When the tactile estimate says the cable is about to slip out of the moving gripper,
      regrasp at once.
    root:
      sequence:
        name: emergency regrasp
        memory: true   # once triggered, finish the regrasp even if the condition clears
        children:
          - behaviour: CableAboutToFall
          - behaviour: EmergencyRegrasp

  regular_regrasp:
    doc: >-
      At the end of the moving gripper's workspace along the cable, feed the cable to the
      fixed gripper and grip again next to it.
    ports:
      travelled_m: {direction: out, doc: TCP travel along the cable when the bound was checked}
    root:
      sequence:
        name: regrasp at the workspace bound
        memory: true
        children:
          - behaviour: AtWorkspaceBound
            params: {travel_m: 0.45}
            ports: {travelled_m: "{travelled_m}"}
          - behaviour: FeedToFixedGripper
