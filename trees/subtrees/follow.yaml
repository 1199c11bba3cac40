cabletree: 1
doc: Following a cable with the tactile-reactive gripper, regrasping as needed.
import: [regrasp.yaml]
trees:
  follow_to_end:
    doc: >-
      Slide along the cable until the plug is felt (SUCCESS) or the cable ends (SUCCESS);
      FAILURE when the cable is lost. Higher-priority branches are re-checked every tick.
    ports:
      followed_m: out
    root:
      selector:
        name: follow to the end
        memory: false
        children:
          - behaviour: PlugFelt
          - success_is_running:          # a finished regrasp means: keep following
              name: after an emergency regrasp, go on
              child: {subtree: emergency_regrasp}
          - success_is_running:
              name: after a regular regrasp, go on
              child: {subtree: regular_regrasp}
          - behaviour: FollowCable
            ports: {followed_m: "{followed_m}"}
