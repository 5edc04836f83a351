// The hexapod's twelve servos and its two tripods. Legs L1 L2 L3 (left,
// front to back) and R1 R2 R3; servo 2*leg swings the leg (alpha), servo
// 2*leg+1 lifts it (beta). Tripod A is L1, R2, L3; tripod B is R1, L2, R3.
// Alpha -1..+1 (back..forward) is 1500 -/+ 500 us on the left and mirrored
// on the right (the servos face the other way); beta 0..1 (down..up) is
// 1000..2000 us.

#ifndef CCBETA_ROBOT_LEGS_H_
#define CCBETA_ROBOT_LEGS_H_

#include "robot/hexapod_model.h"
#include "robot/servo_protocol.h"

namespace ccbeta::robot {

// Every leg of a tripod at its group's angles.
Positions PositionsFor(const hexapod::Group& a, const hexapod::Group& b);

// Each tripod's angles as the mean over its three legs.
void GroupsFrom(const Positions& positions, hexapod::Group* a, hexapod::Group* b);

}  // namespace ccbeta::robot

#endif  // CCBETA_ROBOT_LEGS_H_
