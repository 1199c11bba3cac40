<root BTCPP_format="4">
  <BehaviorTree ID="main">
    <Sequence>
      <GraspCabel gripper="moving"/>
    </Sequence>
  </BehaviorTree>
</root>
