# dp-hil: a liveliness token of the namespace appeared or went away, as the recorder saw it.
# Recorded on /{ns}/alive (the recorder's own channel; nothing publishes it on Zenoh).

# Definition version; bumped on any change to the fields below.
uint8 VERSION = 1

# stamp: the message's log time in the recording (receive time, or simulated time in a
# lockstep recording); frame_id: empty.
std_msgs/Header header
# The token's key, {ns}/alive/{role} or {ns}/alive/{role}/{zid}.
string key
# true: the token appeared; false: it went away.
bool alive
