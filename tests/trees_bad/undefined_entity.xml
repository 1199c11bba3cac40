<root BTCPP_format="4">
  <BehaviorTree ID="main">
    <Wait name="&secret;" duration_s="1.0"/>
  </BehaviorTree>
</root>
