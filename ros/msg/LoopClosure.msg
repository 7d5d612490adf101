# hitpr_ros/LoopClosure: the cloud of `stamp` recognised as a stored place of the map and
# confirmed by registration against the place's geometry. Published by hitpr_ros on
# ~loop_closures for every verified match; a SLAM back end adds it as a constraint.
uint8 VERIFIED=1
uint8 verdict              # VERIFIED (only verified matches are published)
time stamp                 # the query cloud's header.stamp
string frame_id            # the query cloud's header.frame_id (the sensor frame)
string map
uint64 place_id
string place_session
float64 place_timestamp    # seconds, as stored with the place
bool place_has_pose
float64[7] place_pose      # the place's stored pose (x y z qx qy qz qw), zeros without one
# The query sensor in the place's sensor frame: pose(place) * relative_pose = pose(query);
# x y z qx qy qz qw (a turn about z).
float64[7] relative_pose
# Of relative_pose, row-major over (x, y, z, roll, pitch, yaw): diagonal, translation
# variance (max(rmse, 0.05 m) / sqrt(fitness))^2, rotation variance that over (10 m)^2.
float64[36] covariance
float32 score              # descriptor cosine similarity
float32 fitness            # share of query points within 0.5 m of the place's points
float32 rmse               # metres, over those points
float32 overlap            # share of the place's points in the query's view that it matched
float32 ambiguity          # best other position's fit against this one (well below 1: distinct)
