# @package _global_
defaults:
  - quick/conservative
