# Fully actuated planar vehicle: x = position, x' = wind + u. The uav3 scenario runs on it.
name: planar_uav
wind: [0.0, 0.0]
