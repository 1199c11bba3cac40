<root BTCPP_format="4">
  <BehaviorTree ID="main">
    <Sequence>
      <PlugFelt/>
  </BehaviorTree>
</root>
