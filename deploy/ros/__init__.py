"""ROS 2 on the wire and on disk: CDR messages and zenoh keys (`messages`), MCAP recording and the
split per run (`recording`), and playback of a recording into the Rerun view (`playback`)."""
