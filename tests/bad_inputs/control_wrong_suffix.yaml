length: 120
