cabletree: 1
doc: >-
  Follow a headphone cable to its plug, then insert the plug into the jack: follow -> plug
  felt -> release the fixed gripper -> move over the jack -> align by touch -> insert ->
  ease the grip so that the pin settles on the bore's axis.
import: [subtrees/follow.yaml, subtrees/insert.yaml]
main: headphone_insertion
trees:
  headphone_insertion:
    sequence:
      name: headphone insertion
      memory: true
      children:
        - behaviour: GraspCable
          name: grip next to the fixed gripper
          params: {gripper: moving, current_ma: 300.0}
        - subtree: follow_to_end
          ports: {followed_m: "{followed_m}"}
        - behaviour: PlugFelt            # the cable may have ended without a plug
          name: plug in the grip
        - behaviour: GraspCable          # squeeze the housing: it must not turn in the grip
          name: squeeze the plug         # (a wedged housing turns straight slowly: 8 s)
          params: {gripper: moving, current_ma: 800.0, min_object_width_m: 0.003,
                   timeout_s: 8.0}
        - behaviour: OpenGripper
          name: release the fixed gripper
          params: {gripper: fixed}
        - behaviour: MoveToJack
          name: move over the jack
          params: {landmark: jack, offset_m: [0.0, 0.0, 0.06], speed_m_s: 0.05}
          ports: {jack_pose: "{jack_pose}"}
        - subtree: align_and_insert
          ports: {jack_pose: "{jack_pose}", inserted: "{inserted}"}
        # Seated, the pin goes where the fingers hold the housing: where the alignment left
        # the TCP a little off the bore's axis, the squeezed plug presses the pin into the
        # bore's wall. Eased (ramped down to 150 mA over 0.4 s), the plug shifts in the grip
        # until the bore centres the pin; any less current and the housing slides up in the
        # grip. How these values were measured: docs/demo_tree.md.
        - behaviour: GraspCable
          name: ease the grip
          params: {gripper: moving, current_ma: 150.0, min_object_width_m: 0.003, ramp_s: 0.4}
        - behaviour: Wait
          name: let the pin settle
          params: {duration_s: 1.0}
