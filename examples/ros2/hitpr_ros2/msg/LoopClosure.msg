# hitpr_ros2/LoopClosure: the ROS 2 twin of hitpr_ros/LoopClosure (ros/msg/LoopClosure.msg),
# field for field; see there for each field's meaning.
uint8 VERIFIED=1
uint8 verdict
builtin_interfaces/Time stamp
string frame_id
string map
uint64 place_id
string place_session
float64 place_timestamp
bool place_has_pose
float64[7] place_pose
float64[7] relative_pose
float64[36] covariance
float32 score
float32 fitness
float32 rmse
float32 overlap
float32 ambiguity
