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
        # the TCP off the bore's axis, the squeezed plug presses the pin into the bore's wall
        # (traced on bench insertion: 15 mm in, 0.45-0.70 mm off the axis on 5 of 20 trials,
        # judged not seated). Eased, the plug shifts in the grip until the bore centres the
        # pin. 150 mA was chosen on those trials (cabletree bench insertion, 20 trials: 14
        # seated without the ease, 16 at 75 mA, 19 at 150 mA; 10 more, not used to choose
        # it: 8): at 100 mA and below the housing slid up in the eased grip, leaving the pin
        # 2-4 mm short of the seat, and at 50 mA one plug toppled out under the cable's weight.
        # The ease is ramped: the push leaves the housing pressed 0.6-0.8 mm into the jack's
        # top, and eased at once (800 -> 150 mA in one command) two plugs sprang 2 mm up in
        # the grip, 13.5 and 13.9 mm deep, short of the seat (seeds 1014190122, 76048053);
        # ramped over 1 s, both rose only to the top (15.2, 15.3 mm), but the demo's seed 0
        # then kept its pin 0.54 mm off the bore's axis, where the quicker ease had let it
        # centre. Over 0.4 s: seed 0 seated 0.37 mm off, 1014190122 15.1 mm deep.
        - behaviour: GraspCable
          name: ease the grip
          params: {gripper: moving, current_ma: 150.0, min_object_width_m: 0.003, ramp_s: 0.4}
        - behaviour: Wait
          name: let the pin settle
          params: {duration_s: 1.0}
