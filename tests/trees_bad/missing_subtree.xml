<root BTCPP_format="4" main_tree_to_execute="main">
  <BehaviorTree ID="main">
    <Sequence name="main">
      <GraspCable gripper="moving"/>
      <SubTree ID="follow_to_nowhere"/>
    </Sequence>
  </BehaviorTree>
</root>
