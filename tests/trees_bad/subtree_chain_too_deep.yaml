# expect: 5:3 tree 'level0' nests deeper than 100 levels
cabletree: 1
main: level0
trees:
  level0:
    {inverter: {child: {subtree: level1}}}
  level1:
    {inverter: {child: {subtree: level2}}}
  level2:
    {inverter: {child: {subtree: level3}}}
  level3:
    {inverter: {child: {subtree: level4}}}
  level4:
    {inverter: {child: {subtree: level5}}}
  level5:
    {inverter: {child: {subtree: level6}}}
  level6:
    {inverter: {child: {subtree: level7}}}
  level7:
    {inverter: {child: {subtree: level8}}}
  level8:
    {inverter: {child: {subtree: level9}}}
  level9:
    {inverter: {child: {subtree: level10}}}
  level10:
    {inverter: {child: {subtree: level11}}}
  level11:
    {inverter: {child: {subtree: level12}}}
  level12:
    {inverter: {child: {subtree: level13}}}
  level13:
    {inverter: {child: {subtree: level14}}}
  level14:
    {inverter: {child: {subtree: level15}}}
  level15:
    {inverter: {child: {subtree: level16}}}
  level16:
    {inverter: {child: {subtree: level17}}}
  level17:
    {inverter: {child: {subtree: level18}}}
  level18:
    {inverter: {child: {subtree: level19}}}
  level19:
    {inverter: {child: {subtree: level20}}}
  level20:
    {inverter: {child: {subtree: level21}}}
  level21:
    {inverter: {child: {subtree: level22}}}
  level22:
    {inverter: {child: {subtree: level23}}}
  level23:
    {inverter: {child: {subtree: level24}}}
  level24:
    {inverter: {child: {subtree: level25}}}
  level25:
    {inverter: {child: {subtree: level26}}}
  level26:
    {inverter: {child: {subtree: level27}}}
  level27:
    {inverter: {child: {subtree: level28}}}
  level28:
    {inverter: {child: {subtree: level29}}}
  level29:
    {inverter: {child: {subtree: level30}}}
  level30:
    {inverter: {child: {subtree: level31}}}
  level31:
    {inverter: {child: {subtree: level32}}}
  level32:
    {inverter: {child: {subtree: level33}}}
  level33:
    {inverter: {child: {subtree: level34}}}
  level34:
    {inverter: {child: {subtree: level35}}}
  level35:
    {inverter: {child: {subtree: level36}}}
  level36:
    {inverter: {child: {subtree: level37}}}
  level37:
    {inverter: {child: {subtree: level38}}}
  level38:
    {inverter: {child: {subtree: level39}}}
  level39:
    {inverter: {child: {subtree: level40}}}
  level40:
    {inverter: {child: {subtree: level41}}}
  level41:
    {inverter: {child: {subtree: level42}}}
  level42:
    {inverter: {child: {subtree: level43}}}
  level43:
    {inverter: {child: {subtree: level44}}}
  level44:
    {inverter: {child: {subtree: level45}}}
  level45:
    {inverter: {child: {subtree: level46}}}
  level46:
    {inverter: {child: {subtree: level47}}}
  level47:
    {inverter: {child: {subtree: level48}}}
  level48:
    {inverter: {child: {subtree: level49}}}
  level49:
    {inverter: {child: {subtree: level50}}}
  level50:
    {inverter: {child: {subtree: level51}}}
  level51:
    {inverter: {child: {subtree: level52}}}
  level52:
    {inverter: {child: {subtree: level53}}}
  level53:
    {inverter: {child: {subtree: level54}}}
  level54:
    {inverter: {child: {subtree: level55}}}
  level55:
    {inverter: {child: {subtree: level56}}}
  level56:
    {inverter: {child: {subtree: level57}}}
  level57:
    {inverter: {child: {subtree: level58}}}
  level58:
    {inverter: {child: {subtree: level59}}}
  level59:
    {inverter: {child: {subtree: level60}}}
  level60:
    {inverter: {child: {subtree: level61}}}
  level61:
    {inverter: {child: {subtree: level62}}}
  level62:
    {inverter: {child: {subtree: level63}}}
  level63:
    {inverter: {child: {subtree: level64}}}
  level64:
    {inverter: {child: {subtree: level65}}}
  level65:
    {inverter: {child: {subtree: level66}}}
  level66:
    {inverter: {child: {subtree: level67}}}
  level67:
    {inverter: {child: {subtree: level68}}}
  level68:
    {inverter: {child: {subtree: level69}}}
  level69:
    {inverter: {child: {subtree: level70}}}
  level70:
    {inverter: {child: {subtree: level71}}}
  level71:
    {inverter: {child: {subtree: level72}}}
  level72:
    {inverter: {child: {subtree: level73}}}
  level73:
    {inverter: {child: {subtree: level74}}}
  level74:
    {inverter: {child: {subtree: level75}}}
  level75:
    {inverter: {child: {subtree: level76}}}
  level76:
    {inverter: {child: {subtree: level77}}}
  level77:
    {inverter: {child: {subtree: level78}}}
  level78:
    {inverter: {child: {subtree: level79}}}
  level79:
    {inverter: {child: {subtree: level80}}}
  level80:
    {inverter: {child: {subtree: level81}}}
  level81:
    {inverter: {child: {subtree: level82}}}
  level82:
    {inverter: {child: {subtree: level83}}}
  level83:
    {inverter: {child: {subtree: level84}}}
  level84:
    {inverter: {child: {subtree: level85}}}
  level85:
    {inverter: {child: {subtree: level86}}}
  level86:
    {inverter: {child: {subtree: level87}}}
  level87:
    {inverter: {child: {subtree: level88}}}
  level88:
    {inverter: {child: {subtree: level89}}}
  level89:
    {inverter: {child: {subtree: level90}}}
  level90:
    {inverter: {child: {subtree: level91}}}
  level91:
    {inverter: {child: {subtree: level92}}}
  level92:
    {inverter: {child: {subtree: level93}}}
  level93:
    {inverter: {child: {subtree: level94}}}
  level94:
    {inverter: {child: {subtree: level95}}}
  level95:
    {inverter: {child: {subtree: level96}}}
  level96:
    {inverter: {child: {subtree: level97}}}
  level97:
    {inverter: {child: {subtree: level98}}}
  level98:
    {inverter: {child: {subtree: level99}}}
  level99:
    {inverter: {child: {subtree: level100}}}
  level100:
    {inverter: {child: {subtree: level101}}}
  level101:
    {inverter: {child: {subtree: level102}}}
  level102:
    {inverter: {child: {subtree: level103}}}
  level103:
    {inverter: {child: {subtree: level104}}}
  level104:
    {inverter: {child: {subtree: level105}}}
  level105:
    {inverter: {child: {subtree: level106}}}
  level106:
    {inverter: {child: {subtree: level107}}}
  level107:
    {inverter: {child: {subtree: level108}}}
  level108:
    {inverter: {child: {subtree: level109}}}
  level109:
    {inverter: {child: {subtree: level110}}}
  level110:
    {inverter: {child: {subtree: level111}}}
  level111:
    {inverter: {child: {subtree: level112}}}
  level112:
    {inverter: {child: {subtree: level113}}}
  level113:
    {inverter: {child: {subtree: level114}}}
  level114:
    {inverter: {child: {subtree: level115}}}
  level115:
    {inverter: {child: {subtree: level116}}}
  level116:
    {inverter: {child: {subtree: level117}}}
  level117:
    {inverter: {child: {subtree: level118}}}
  level118:
    {inverter: {child: {subtree: level119}}}
  level119:
    {behaviour: Wait, params: {duration_s: 0.1}}
