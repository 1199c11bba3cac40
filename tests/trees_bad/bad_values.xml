<root BTCPP_format="4">
  <BehaviorTree ID="main">
    <Sequence>
      <GraspCable gripper="sideways" current_ma="lots"/>
      <RetryUntilSuccessful num_attempts="0">
        <OpenGripper/>
      </RetryUntilSuccessful>
      <Timeout>
        <InsertPlug jack_pose="{jack_pose}" colour="red"/>
      </Timeout>
    </Sequence>
  </BehaviorTree>
</root>
