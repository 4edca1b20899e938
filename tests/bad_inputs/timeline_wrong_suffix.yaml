length_seconds: 8
