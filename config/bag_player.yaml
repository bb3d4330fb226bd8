# bag_player parameters (defaults). Use: bag_player --ros-args --params-file config/bag_player.yaml -p bag:=PATH
bag_player:
  ros__parameters:
    bag: ""                    # bag directory or .mcap file (required)
    rate: 1.0                  # playback speed factor
    loop: false                # start again at the end
    start_offset: 0.0          # [s] skip this much of the bag's beginning
    topics: ["*"]              # exact names or shell patterns
    remap: ""                  # comma separated /from:=/to pairs
    clock: 0.0                 # [Hz] publish the bag time on /clock; 0 = off
    delay: 0.0                 # [s] wait before playing (discovery)
    wait_for_subscribers: 0    # wait until every played topic has this many subscribers (0 = no wait)
    wait_timeout: 10.0         # [s] longest wait for subscribers
    qos_depth: 1000            # KEEP_LAST depth of the playback publishers
    ack_timeout: 5.0           # [s] at the end, wait for reliable subscribers to acknowledge
    exit_on_end: true          # exit when done (false: stay up)
