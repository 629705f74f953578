# collision CBFs only: the paper's "h(x) disabled"
name: none
