name: two_level  # appendix: pred_VCReg prediction space + VF planning space, h between them
