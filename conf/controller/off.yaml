# raw desired input, no safety filter
name: off
