<?xml version="1.0"?>
<!DOCTYPE root SYSTEM "file:///etc/passwd">
<root BTCPP_format="4">
  <BehaviorTree ID="main">
    <Wait duration_s="1.0"/>
  </BehaviorTree>
</root>
