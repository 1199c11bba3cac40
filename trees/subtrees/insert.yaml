cabletree: 1
doc: Inserting a plug held in the moving gripper into a jack.
trees:
  align_and_insert:
    doc: Align the plug by touch over the jack, then push it in; each step time-limited.
    ports:
      jack_pose: {direction: in, doc: calibrated pose of the jack}
      inserted: out
    root:
      sequence:
        name: align and insert
        memory: true
        children:
          - timeout:
              duration_s: 15.0
              child:
                behaviour: AlignPlug
                params: {timeout_s: 14.0}
                ports: {jack_pose: "{jack_pose}"}
          - timeout:
              duration_s: 61.0
              child:
                behaviour: InsertPlug
                params: {depth_m: 0.015, speed_m_s: 0.005}   # the pin's length: housing on the top
                ports: {jack_pose: "{jack_pose}", inserted: "{inserted}"}
