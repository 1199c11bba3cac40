cabletree: 1
doc: >-
  The paper's cable following: grip next to the fixed gripper, then slide along the cable with
  regular regrasps at the workspace bound and emergency regrasps when the cable is about to
  fall, until the plug is felt or the cable ends.
import: [subtrees/follow.yaml]
main: follow_cable
trees:
  follow_cable:
    sequence:
      name: follow cable
      memory: true
      children:
        - behaviour: GraspCable
          name: grip next to the fixed gripper
          params: {gripper: moving, current_ma: 300.0}
        - subtree: follow_to_end
          ports: {followed_m: "{followed_m}"}
